# libFuzzer targets (configured only with -DAR3L_FUZZ=ON, clang; see README.md here). Every
# source is compiled with -fsanitize=fuzzer-no-link,address,undefined (top-level
# CMakeLists.txt), the targets are linked with -fsanitize=fuzzer,address,undefined.
#
# The Torch-free sources the targets exercise are compiled here once, rather than taken from
# the rooms' libraries: those also hold code that needs SQLite, the gRPC services or LibTorch,
# and the fuzz build stays small (it is part of `make test`).
find_package(nlohmann_json 3 REQUIRED)
set(root ${PROJECT_SOURCE_DIR})

add_library(ar3l_fuzz_labeler STATIC
  ${root}/services/labeler/core/answer_parser.cc
  ${root}/services/labeler/core/http_client.cc
  ${root}/services/labeler/core/prompts.cc
  ${root}/services/labeler/core/vlm_wire.cc
)
target_include_directories(ar3l_fuzz_labeler PUBLIC ${root})
target_link_libraries(ar3l_fuzz_labeler
  PUBLIC ar3l_common Threads::Threads CURL::libcurl
  PRIVATE nlohmann_json::nlohmann_json)

add_library(ar3l_fuzz_reward STATIC
  ${root}/services/reward/checkpoint_envelope.cc
  ${root}/services/reward/dual_rule.cc
  ${root}/services/reward/model_config.cc
  ${root}/services/reward/engine/session_settings.cc
)
target_include_directories(ar3l_fuzz_reward PUBLIC ${root})
target_link_libraries(ar3l_fuzz_reward PUBLIC ar3l_common)

# The handlers' request conversions and the engine's input side.
add_library(ar3l_fuzz_reward_server STATIC
  ${root}/services/reward/compute_pool.cc
  ${root}/services/reward/engine/frame_intake.cc
  ${root}/services/reward/server/convert.cc
)
target_include_directories(ar3l_fuzz_reward_server PUBLIC ${root})
target_link_libraries(ar3l_fuzz_reward_server
  PUBLIC ar3l_fuzz_reward ar3l_proto ar3l_proto_image Threads::Threads)

# ar3l_add_fuzzer(name SOURCES ... LIBS ...): the binary fuzz_<name>; its seeds are
# corpus/<name>/, its dictionary (if any) dict/<name>.dict.
set(AR3L_FUZZ_TARGETS "" CACHE INTERNAL "")
function(ar3l_add_fuzzer name)
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(fuzz_${name} ${ARG_SOURCES})
  target_link_libraries(fuzz_${name} PRIVATE ${ARG_LIBS})
  target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer,address,undefined)
  set(AR3L_FUZZ_TARGETS ${AR3L_FUZZ_TARGETS} ${name} CACHE INTERNAL "")
endfunction()

ar3l_add_fuzzer(vlm_reply SOURCES vlm_reply_fuzzer.cc LIBS ar3l_fuzz_labeler)
ar3l_add_fuzzer(vlm_wire_helpers SOURCES vlm_wire_helpers_fuzzer.cc LIBS ar3l_fuzz_labeler)
ar3l_add_fuzzer(http_client_reply SOURCES http_client_reply_fuzzer.cc LIBS ar3l_fuzz_labeler)
ar3l_add_fuzzer(answer_parser SOURCES answer_parser_fuzzer.cc LIBS ar3l_fuzz_labeler)
ar3l_add_fuzzer(image SOURCES image_fuzzer.cc LIBS ar3l_common)
ar3l_add_fuzzer(http_request_head SOURCES http_request_head_fuzzer.cc LIBS ar3l_server_support)
ar3l_add_fuzzer(config_text SOURCES config_text_fuzzer.cc LIBS ar3l_fuzz_reward)
ar3l_add_fuzzer(checkpoint_envelope SOURCES checkpoint_envelope_fuzzer.cc LIBS ar3l_fuzz_reward)
ar3l_add_fuzzer(proto_requests SOURCES proto_requests_fuzzer.cc proto_mutator.cc
                LIBS ar3l_fuzz_reward_server)

# The list the runner (tests/fuzz/run-fuzzers) reads.
file(WRITE ${CMAKE_BINARY_DIR}/fuzz-targets.txt "")
foreach(name IN LISTS AR3L_FUZZ_TARGETS)
  file(APPEND ${CMAKE_BINARY_DIR}/fuzz-targets.txt "${name}\n")
endforeach()

# The seed writer (`make fuzz-seeds`): not part of the build, only run to refresh corpus/.
find_package(ZLIB)
if(ZLIB_FOUND)
  add_executable(fuzz_make_seeds EXCLUDE_FROM_ALL make_seeds.cc)
  target_link_libraries(fuzz_make_seeds PRIVATE ar3l_fuzz_reward ar3l_proto ZLIB::ZLIB)
  target_link_options(fuzz_make_seeds PRIVATE -fsanitize=address,undefined)
endif()

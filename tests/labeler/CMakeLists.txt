# Tests of the labeler (services/labeler).
find_package(nlohmann_json 3 REQUIRED)

# Prompts, answer parsing, scripted teacher, wire formats, limits, the double check's rule:
# no servers.
ar3l_add_test(labeler_unit_tests
  SOURCES parsing_test.cc core_unit_test.cc double_check_test.cc
  LIBS ar3l_labeler_core nlohmann_json::nlohmann_json)

# The fake VLM server (tests/fake_vlm) as a process for C++ tests.
add_library(ar3l_fake_vlm fake_vlm.cc)
target_include_directories(ar3l_fake_vlm PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_fake_vlm PUBLIC ar3l_server_process ar3l_labeler_core
                      nlohmann_json::nlohmann_json GTest::gtest)
target_compile_definitions(ar3l_fake_vlm
  PRIVATE AR3L_FAKE_VLM_SCRIPT="${PROJECT_SOURCE_DIR}/tests/fake_vlm/fake_vlm_server.py")

# The labeler core over real HTTP against the fake VLM.
ar3l_add_test(labeler_http_tests
  SOURCES labeler_http_test.cc
  LIBS ar3l_labeler_core ar3l_fake_vlm ar3l_storage)

# The cap on a VLM response's decoded size (plain, chunked, gzip bomb) against a canned
# loopback HTTP server.
ar3l_add_test(labeler_http_limit_tests
  SOURCES http_limits_test.cc
  LIBS ar3l_labeler_core)

# ar3l-labeler serve against a real reward server and the fake VLM.
ar3l_add_test(labeler_serve_tests
  SOURCES serve_e2e_test.cc ${PROJECT_SOURCE_DIR}/tests/client/test_frames.cc
  LIBS ar3l_client ar3l_server_process ar3l_fake_vlm ar3l_test_support)
target_compile_definitions(labeler_serve_tests PRIVATE AR3L_LABELER_PATH="$<TARGET_FILE:ar3l-labeler>")
add_dependencies(labeler_serve_tests ar3l-labeler)

# batch / eval: the machinery in-process (pair folders, frame sampling, the job runner with the
# scripted teacher, the report, exports).
ar3l_add_test(labeler_batch_unit_tests
  SOURCES batch_unit_test.cc
  LIBS ar3l_labeler_commands ar3l_storage nlohmann_json::nlohmann_json)

# batch / eval end to end: the binary against the fake VLM, a reward server for --push.
ar3l_add_test(labeler_batch_tests
  SOURCES batch_eval_test.cc command_runner.cc
  LIBS ar3l_client ar3l_server_process ar3l_fake_vlm ar3l_storage nlohmann_json::nlohmann_json)
target_compile_definitions(labeler_batch_tests PRIVATE AR3L_LABELER_PATH="$<TARGET_FILE:ar3l-labeler>")
add_dependencies(labeler_batch_tests ar3l-labeler)

# The labeler core: VLM backends over HTTP (libcurl), the paper's prompts, answer parsing,
# retries, rate limits, budget and response cache, and the backend/labeler flags. It knows
# nothing of gRPC.
add_library(ar3l_labeler_core
  answer_parser.cc
  backends.cc
  cli_options.cc
  double_check.cc
  http_client.cc
  labeler.cc
  limits.cc
  prompts.cc
  scripted_teacher.cc
  vlm_wire.cc
)
target_include_directories(ar3l_labeler_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_labeler_core
  PUBLIC ar3l_common ar3l_storage Threads::Threads
  PRIVATE CURL::libcurl nlohmann_json::nlohmann_json)

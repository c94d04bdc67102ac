# The labeler: VLM backends over HTTP (libcurl), the paper's prompts, answer parsing, retries,
# rate limits, budget and response cache. The core library knows nothing of gRPC.
find_package(nlohmann_json 3 REQUIRED)

add_library(ar3l_labeler_core
  answer_parser.cc
  backends.cc
  cli_options.cc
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

# gRPC front end (LabelerService), the pull loop over reward servers, and the binary.
add_library(ar3l_labeler_grpc
  labeler_service.cc
  pull_loop.cc
  serve_command.cc
)
target_include_directories(ar3l_labeler_grpc PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_labeler_grpc
  PUBLIC ar3l_labeler_core ar3l_client ar3l_proto ar3l_grpc_support ar3l_proto_image)

add_executable(ar3l-labeler main.cc)
target_link_libraries(ar3l-labeler PRIVATE ar3l_labeler_grpc ar3l_labeler_commands Threads::Threads)

# `batch` and `eval` (RunBatch, RunEval): offline labelling of pair folders and reward-session
# frames into the labeler database, exports, pushes to a reward session, the accuracy report.
add_library(ar3l_labeler_commands
  batch_command.cc
  batch_export.cc
  batch_flags.cc
  batch_job.cc
  batch_push.cc
  eval_command.cc
  eval_report.cc
  label_pool.cc
  pair_dataset.cc
  progress.cc
)
target_include_directories(ar3l_labeler_commands PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_labeler_commands
  PUBLIC ar3l_labeler_core ar3l_storage ar3l_client Threads::Threads
  PRIVATE nlohmann_json::nlohmann_json)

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

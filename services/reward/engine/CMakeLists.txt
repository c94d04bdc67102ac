# The reward engine: sessions, per-env stream state, replay buffer, sampler, online trainer.
# Knows nothing of gRPC; the handlers translate to and from it.
add_library(ar3l_reward_engine
  batch_input.cc
  env_streams.cc
  pass_scoring.cc
  relabeler.cc
  replay_buffer.cc
  session.cc
  session_manager.cc
  session_settings.cc
)
target_include_directories(ar3l_reward_engine PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_reward_engine PUBLIC ar3l_reward_models ar3l_storage ar3l_common)

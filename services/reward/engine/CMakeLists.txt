# The reward engine: sessions, per-env stream state, replay buffer, sampler, online trainer.
# Knows nothing of gRPC; the handlers translate to and from it.
add_library(ar3l_reward_engine
  candidate_scoring.cc
  env_streams.cc
  frame_intake.cc
  inference_batcher.cc
  live_scorer.cc
  online_trainer.cc
  pass_scoring.cc
  query_sampler.cc
  relabeler.cc
  replay_buffer.cc
  reward_trace.cc
  session.cc
  session_manager.cc
  session_settings.cc
)
target_include_directories(ar3l_reward_engine PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_reward_engine PUBLIC ar3l_reward_models ar3l_storage ar3l_common)

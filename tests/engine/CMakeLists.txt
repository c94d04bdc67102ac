ar3l_add_test(engine_tests TORCH_MAIN
  SOURCES env_streams_test.cc inference_batcher_test.cc query_sampler_test.cc relabeler_test.cc
          replay_buffer_test.cc candidate_scoring_test.cc label_efficiency_test.cc
          session_test.cc reward_trace_test.cc
          session_manager_test.cc
  LIBS ar3l_reward_engine ar3l_test_support)

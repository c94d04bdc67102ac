ar3l_add_test(engine_tests
  SOURCES env_streams_test.cc replay_buffer_test.cc
  LIBS ar3l_reward_engine)

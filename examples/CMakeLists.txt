# Example programs. ringworld_models is `make demo` until the full RingWorld RL job (reward
# server + labeler + Python trainer) lands; it reuses the test renderers of tests/support.
add_executable(ringworld_models ringworld_models.cc)
target_link_libraries(ringworld_models PRIVATE ar3l_reward_models ar3l_test_support)

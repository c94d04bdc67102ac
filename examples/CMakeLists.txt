# Example programs. ringworld_models is `make demo` until the full RingWorld RL job (reward
# server + labeler + Python trainer) lands; it reuses the test renderers of tests/support.
add_executable(ringworld_models ringworld_models.cc)
target_link_libraries(ringworld_models PRIVATE ar3l_reward_models ar3l_test_support)

# ar3l-cpp-trainer: a RingWorld trainer and scripted teacher over gRPC, using only the C++
# client (clients/cpp); run it against a running ar3l-reward-server.
add_executable(ar3l-cpp-trainer cpp_trainer.cc)
target_link_libraries(ar3l-cpp-trainer PRIVATE ar3l_client ar3l_test_support)

# Benchmarks: run by `make bench`, figures written to build/bench-results.json.
add_executable(engine_bench engine_bench.cc)
target_link_libraries(engine_bench PRIVATE ar3l_reward_engine ar3l_test_support ar3l_torch benchmark::benchmark)

# End to end over loopback: a real server process and the C++ client's streams.
add_executable(service_bench service_bench.cc)
target_link_libraries(service_bench PRIVATE ar3l_client ar3l_test_support Threads::Threads)
target_compile_definitions(service_bench PRIVATE
  AR3L_REWARD_SERVER_PATH="$<TARGET_FILE:ar3l-reward-server>")
add_dependencies(service_bench ar3l-reward-server)

# Benchmarks: run by `make bench`, figures written to build/bench-results.json.
add_executable(engine_bench engine_bench.cc)
target_link_libraries(engine_bench PRIVATE ar3l_reward_models ar3l_torch benchmark::benchmark)

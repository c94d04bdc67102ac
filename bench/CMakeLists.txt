# Benchmarks: run by `make bench`, figures written to build/bench-results.json.
add_executable(engine_bench engine_bench.cc)
target_link_libraries(engine_bench PRIVATE ar3l_reward_engine ar3l_test_support ar3l_torch benchmark::benchmark)

# End to end over loopback: a real server process and the C++ client's streams.
add_executable(service_bench service_bench.cc)
target_link_libraries(service_bench PRIVATE ar3l_client ar3l_test_support Threads::Threads)
target_compile_definitions(service_bench PRIVATE
  AR3L_REWARD_SERVER_PATH="$<TARGET_FILE:ar3l-reward-server>")
add_dependencies(service_bench ar3l-reward-server)

# The labeler against the fake VLM answering in 300 ms: labels/s with 32 in flight, CPU/query.
add_executable(labeler_bench labeler_bench.cc)
target_link_libraries(labeler_bench PRIVATE ar3l_client ar3l_proto Threads::Threads)
target_compile_definitions(labeler_bench PRIVATE
  AR3L_REWARD_SERVER_PATH="$<TARGET_FILE:ar3l-reward-server>"
  AR3L_LABELER_PATH="$<TARGET_FILE:ar3l-labeler>"
  AR3L_FAKE_VLM_SCRIPT="${PROJECT_SOURCE_DIR}/tests/fake_vlm/fake_vlm_server.py")
add_dependencies(labeler_bench ar3l-reward-server ar3l-labeler)

# A restart on a database with 20k labels in one session: seconds, RSS, training speed.
add_executable(restore_bench restore_bench.cc)
target_link_libraries(restore_bench PRIVATE ar3l_client ar3l_storage ar3l_opencv)
target_compile_definitions(restore_bench PRIVATE
  AR3L_REWARD_SERVER_PATH="$<TARGET_FILE:ar3l-reward-server>")
add_dependencies(restore_bench ar3l-reward-server)

# Accuracy under label noise: held-out accuracy with 20% of the training labels flipped, the
# label-noise filter off and on (docs/benchmarks.md "Label noise"). Not run by `make bench`.
add_executable(noise_bench noise_bench.cc)
target_link_libraries(noise_bench PRIVATE ar3l_reward_models ar3l_test_support)

# Relative reward calibration (the paper's Figure 1): held-out pair accuracy and the rank
# correlation of the cumulative relative reward with time along the demos, per training
# variant. Reads ../shared/datasets; not part of `make bench` (minutes per task).
# The demos are GIFs, which OpenCV 4.6 does not read: Debian's giflib decodes them.
find_package(GIF REQUIRED)
add_executable(calibration_bench calibration_bench.cc)
target_link_libraries(calibration_bench PRIVATE ar3l_reward_models ar3l_opencv GIF::GIF)
target_compile_definitions(calibration_bench PRIVATE AR3L_SHARED_DIR="${AR3L_SHARED_DIR}")

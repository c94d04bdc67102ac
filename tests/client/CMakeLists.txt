# Tests of the C++ client (clients/cpp) against the real ar3l-reward-server binary.
#
# ar3l_server_process: the reusable fixture of tests/client/server_process.h (ServerProcess,
# ServerTest) for any integration test that needs a running server; it builds the server first.
add_library(ar3l_server_process server_process.cc)
target_include_directories(ar3l_server_process PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_server_process PUBLIC GTest::gtest)
target_compile_definitions(ar3l_server_process
  PRIVATE AR3L_REWARD_SERVER_PATH="$<TARGET_FILE:ar3l-reward-server>")
add_dependencies(ar3l_server_process ar3l-reward-server)

ar3l_add_test(client_tests
  SOURCES client_test.cc client_unit_test.cc tls_test.cc test_frames.cc
  LIBS ar3l_client ar3l_server_process ar3l_test_support)

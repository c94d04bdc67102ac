# The reward service end to end against the real server binary.
ar3l_add_test(service_tests
  SOURCES service_test.cc shutdown_test.cc ${PROJECT_SOURCE_DIR}/tests/client/test_frames.cc
  LIBS ar3l_client ar3l_server_process ar3l_storage ar3l_test_support)

# Faults from outside the protocol (a second server on the database, files turning
# read-only) against the real server binary.
ar3l_add_test(fault_tests
  SOURCES fault_test.cc ${PROJECT_SOURCE_DIR}/tests/client/test_frames.cc
  LIBS ar3l_client ar3l_server_process ar3l_storage ar3l_test_support)

# The server's proto <-> engine conversions without a server (convert.h).
ar3l_add_test(server_convert_tests SOURCES convert_test.cc LIBS ar3l_reward_grpc)

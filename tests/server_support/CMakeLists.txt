# The HTTP server that exposes /metrics and /healthz (limits, eviction, dispatch).
ar3l_add_test(server_support_http_tests SOURCES http_server_test.cc LIBS ar3l_server_support)

# Frame decoding: validation of untrusted bytes, color conversion, resize, CHW tensor layout.
ar3l_add_test(common_image_tests SOURCES image_test.cc LIBS ar3l_common PNG::PNG JPEG::JPEG)

# Prometheus metrics registry and text rendering.
ar3l_add_test(common_metrics_tests SOURCES metrics_test.cc LIBS ar3l_common)

# JSON-line logs on spdlog: exact lines of both LogEvent overloads, JsonQuoted, the threshold.
ar3l_add_test(common_log_tests SOURCES log_test.cc LIBS ar3l_common)

# Base64 (over OpenSSL, with our strict validation) and SHA-256 hex.
ar3l_add_test(common_codec_tests SOURCES codec_test.cc LIBS ar3l_common)

# Status, StatusOr and their macros (AR3L_ASSIGN_OR_RETURN, AR3L_RETURN_IF_ERROR_WITH_PREFIX).
ar3l_add_test(common_status_tests SOURCES status_test.cc LIBS ar3l_common)

# The command-line and config-file parser (flags.h, over CLI11) and ar3l-reward-server's options
# over it (server_options.cc compiled in: its library would bring the whole engine).
ar3l_add_test(common_flags_tests
  SOURCES flags_test.cc ${PROJECT_SOURCE_DIR}/services/reward/server/server_options.cc
  LIBS ar3l_common)

# Frame decoding: validation of untrusted bytes, color conversion, resize, CHW tensor layout.
ar3l_add_test(common_image_tests SOURCES image_test.cc LIBS ar3l_common PNG::PNG JPEG::JPEG)

# Prometheus metrics registry and text rendering; the HTTP server that exposes it.
ar3l_add_test(common_metrics_tests SOURCES metrics_test.cc http_server_test.cc LIBS ar3l_common)

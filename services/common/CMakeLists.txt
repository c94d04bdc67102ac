# Image decode/resize and error values: everything below the network front ends uses these.
add_library(ar3l_common
  status.cc
  codec.cc
  log.cc
  image.cc
  metrics.cc
  http_server.cc
)
target_include_directories(ar3l_common PUBLIC ${PROJECT_SOURCE_DIR})
find_package(OpenSSL REQUIRED)
target_link_libraries(ar3l_common PUBLIC ar3l_opencv PRIVATE OpenSSL::Crypto)

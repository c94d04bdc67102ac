# Image decode/resize and error values: everything below the network front ends uses these.
add_library(ar3l_common
  status.cc
  codec.cc
  log.cc
  image.cc
  metrics.cc
  http_server.cc
  mapped_file_fault.cc
)
target_include_directories(ar3l_common PUBLIC ${PROJECT_SOURCE_DIR})
find_package(OpenSSL REQUIRED)
target_link_libraries(ar3l_common PUBLIC ar3l_opencv PRIVATE OpenSSL::Crypto PNG::PNG JPEG::JPEG)

# Support for the gRPC front ends (credentials, tokens, port files): grpc++ stays out of
# ar3l_common, which the engine and storage use.
find_package(gRPC CONFIG REQUIRED)
add_library(ar3l_grpc_support grpc_support.cc)
target_include_directories(ar3l_grpc_support PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_grpc_support PUBLIC ar3l_common gRPC::grpc++)

# The wire Image message as an ImageView (front ends only: links the generated protos).
add_library(ar3l_proto_image proto_image.cc)
target_include_directories(ar3l_proto_image PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_proto_image PUBLIC ar3l_common ar3l_proto)

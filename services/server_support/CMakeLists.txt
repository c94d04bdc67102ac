# What the two servers (reward server, labeler) share beyond common/: the HTTP endpoint for
# /metrics and /healthz, the SIGBUS guard for mapped database files, gRPC credentials, tokens
# and port files, and the wire Image message as an ImageView.
add_library(ar3l_server_support
  http_server.cc
  mapped_file_fault.cc
)
target_include_directories(ar3l_server_support PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_server_support PUBLIC ar3l_common)

# grpc++ stays out of ar3l_common, which the engine and storage use.
find_package(gRPC CONFIG REQUIRED)
add_library(ar3l_grpc_support grpc_support.cc)
target_include_directories(ar3l_grpc_support PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_grpc_support PUBLIC ar3l_server_support gRPC::grpc++)

# The wire Image message as an ImageView (front ends only: links the generated protos).
add_library(ar3l_proto_image proto_image.cc)
target_include_directories(ar3l_proto_image PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_proto_image PUBLIC ar3l_common ar3l_proto)

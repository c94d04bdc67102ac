# `ar3l-labeler serve`: the gRPC front end (LabelerService) and the pull loop over reward
# servers.
add_library(ar3l_labeler_grpc
  labeler_service.cc
  pull_loop.cc
  serve_command.cc
)
target_include_directories(ar3l_labeler_grpc PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_labeler_grpc
  PUBLIC ar3l_labeler_core ar3l_client ar3l_proto ar3l_grpc_support ar3l_proto_image)

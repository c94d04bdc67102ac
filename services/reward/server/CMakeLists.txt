# gRPC front end of the reward engine and the ar3l-reward-server binary.
add_library(ar3l_reward_grpc
  call_tracker.cc
  convert.cc
  reward_service.cc
  reward_streams.cc
  server_options.cc
  service_metrics.cc
  session_to_proto.cc
)
target_include_directories(ar3l_reward_grpc PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_reward_grpc PUBLIC ar3l_reward_engine ar3l_proto ar3l_common ar3l_grpc_support ar3l_proto_image)

add_executable(ar3l-reward-server main.cc)
target_link_libraries(ar3l-reward-server PRIVATE ar3l_reward_grpc ar3l_inspector ar3l_grpc_reflection Threads::Threads)

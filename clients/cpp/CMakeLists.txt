# ar3l_client: the thin C++ client of the reward service. A trainer needs only
#   target_link_libraries(my_trainer PRIVATE ar3l_client)
# and #include "clients/cpp/reward_client.h". Generated stubs and grpc++ only: no LibTorch, no
# engine code. (grpc++ comes PUBLIC through ar3l_proto.)
add_library(ar3l_client
  internal.cc
  observation.cc
  result.cc
  reward_client.cc
  reward_stream.cc
)
target_include_directories(ar3l_client PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_client PUBLIC ar3l_proto ar3l_health_proto)

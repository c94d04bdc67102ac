# Small operational tools around the services.
#
# ar3l-health-probe ADDRESS [SERVICE]: one grpc.health.v1.Health/Check through the C++ client
# (clients/cpp); exit 0 when SERVING. The containers' HEALTHCHECK (docker/Dockerfile) runs it.
add_executable(ar3l-health-probe health_probe.cc)
target_link_libraries(ar3l-health-probe PRIVATE ar3l_client)

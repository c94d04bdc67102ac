// What both gRPC servers (reward server, labeler) need around their services: TLS credentials
// and bearer tokens from files, the constant-time token check, status translation, address
// parsing and the port file. Only the network front ends link this (it pulls in grpc++).
#pragma once

#include <grpcpp/grpcpp.h>
#include <grpcpp/impl/server_builder_option.h>
#include <grpcpp/support/server_interceptor.h>

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <utility>

#include "common/status.h"
#include "services/server_support/http_server.h"

namespace ar3l {

StatusOr<std::string> ReadFileToString(const std::string& path);

// The token from the first line of `file` when given (INVALID_ARGUMENT if unreadable or its
// first line is empty), else from the environment variable `env_name` (empty = no token).
StatusOr<std::string> ReadBearerToken(const std::string& file, const std::string& env_name);

// Insecure credentials when `cert_file` is empty; TLS otherwise, requiring and verifying
// client certificates when `client_ca_file` is set. Messages name the flag (--tls-cert, ...).
StatusOr<std::shared_ptr<grpc::ServerCredentials>> ServerCredentialsFromFiles(
    const std::string& cert_file, const std::string& key_file, const std::string& client_ca_file);

// UNAUTHENTICATED unless the call carries `authorization: Bearer <token>` (compared in
// constant time). OK when `token` is empty (no authentication configured).
grpc::Status CheckBearerToken(const grpc::ServerContextBase& context, const std::string& token);

// Puts services we do not implement (gRPC's server reflection) behind the bearer token: a call
// to a method starting with `method_prefix` without the token has every response message
// replaced by a reflection ErrorResponse (UNAUTHENTICATED) and ends with UNAUTHENTICATED, so
// the service describes nothing to an anonymous caller. (gRPC 1.51's server interceptors
// cannot refuse a call before its handler runs.) Register with
// builder.experimental().SetInterceptorCreators(...).
std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface> ReflectionTokenGuard(
    std::string token, std::string method_prefix = "/grpc.reflection.");

// A ServerBuilder option that removes gRPC's reflection plugin (registered for every server
// as soon as grpc++_reflection is linked).
std::unique_ptr<grpc::ServerBuilderOption> WithoutServerReflection();

// Our Status codes are gRPC's.
grpc::Status ToGrpcStatus(const Status& status);

// "host:port" / "[v6]:port" -> host, port. INVALID_ARGUMENT naming `flag`.
StatusOr<std::pair<std::string, uint16_t>> SplitHostPort(const std::string& address,
                                                         const std::string& flag);

// The Prometheus /metrics and /healthz HTTP server on `address` ("HOST:PORT"), started.
// `healthy` false turns /healthz into 503 (e.g. once shutdown begins). INVALID_ARGUMENT (naming
// --metrics-listen) for a bad address; UNAVAILABLE when it cannot be bound.
StatusOr<std::unique_ptr<HttpServer>> StartMetricsServer(const std::string& address,
                                                         const MetricsRegistry* registry,
                                                         std::function<bool()> healthy);

// The start-up both servers share, logged as their JSON lines under `component` ("reward-server",
// "labeler"). Each returns the process exit code on failure (after logging the event), 0 on
// success.
// builder->BuildAndStart(), then every service and `service_name` SERVING on the health
// service. `port` is the one AddListeningPort filled in; when nothing was bound (no server, or
// port 0) logs {"event":"listen","address":`listen`} and returns null (exit 1).
std::unique_ptr<grpc::Server> StartGrpcServer(const char* component, grpc::ServerBuilder* builder,
                                              const std::string& listen, const int* port,
                                              const char* service_name);
// /metrics and /healthz on `listen` unless it is "off" (then *http stays null): on failure
// {"event":"metrics_listen","error":...}, exit 2 for a bad address, 1 when it cannot be bound.
int StartMetricsEndpoint(const char* component, const std::string& listen,
                         const MetricsRegistry* registry, std::function<bool()> healthy,
                         std::unique_ptr<HttpServer>* http);
// The port file at `path` unless it is empty: on failure {"event":"port_file","error":...},
// exit 1.
int WritePortFileOrLog(const char* component, const std::string& path, int port);

// Writes "port\n" to `path` atomically (a temporary file renamed over it), for test harnesses
// and scripts waiting for a server started on port 0.
Status WritePortFile(const std::string& path, int port);

}  // namespace ar3l

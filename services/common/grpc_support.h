// What both gRPC servers (reward server, labeler) need around their services: TLS credentials
// and bearer tokens from files, the constant-time token check, status translation, address
// parsing and the port file. Only the network front ends link this (it pulls in grpc++).
#pragma once

#include <grpcpp/grpcpp.h>

#include <cstdint>
#include <memory>
#include <string>
#include <utility>

#include "services/common/status.h"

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
grpc::Status CheckBearerToken(const grpc::ServerContext& context, const std::string& token);

// Our Status codes are gRPC's.
grpc::Status ToGrpcStatus(const Status& status);

// "host:port" / "[v6]:port" -> host, port. INVALID_ARGUMENT naming `flag`.
StatusOr<std::pair<std::string, uint16_t>> SplitHostPort(const std::string& address,
                                                         const std::string& flag);

// Writes "port\n" to `path` atomically (a temporary file renamed over it), for test harnesses
// and scripts waiting for a server started on port 0.
Status WritePortFile(const std::string& path, int port);

}  // namespace ar3l

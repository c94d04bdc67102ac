#include "services/server_support/grpc_support.h"

#include <grpcpp/impl/server_builder_option.h>
#include <grpcpp/impl/server_builder_plugin.h>
#include <grpcpp/support/server_interceptor.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>

#include "common/log.h"

namespace ar3l {
namespace {

bool SameToken(const std::string& a, const std::string& b) {
  if (a.size() != b.size()) return false;
  unsigned char diff = 0;
  for (size_t i = 0; i < a.size(); ++i) diff |= static_cast<unsigned char>(a[i] ^ b[i]);
  return diff == 0;
}

// ServerReflectionResponse { error_response (7): ErrorResponse { error_code (1): 16,
// error_message (2): ... } }, encoded by hand: the reflection protos are not installed.
std::string ReflectionUnauthenticatedResponse() {
  const std::string message = "missing or wrong bearer token in 'authorization' metadata";
  std::string error;
  error += '\x08';  // field 1, varint
  error += '\x10';  // 16 = UNAUTHENTICATED
  error += '\x12';  // field 2, length-delimited
  error += static_cast<char>(message.size());
  error += message;
  std::string response;
  response += '\x3a';  // field 7, length-delimited
  response += static_cast<char>(error.size());
  response += error;
  return response;
}

class ReflectionGuardInterceptor final : public grpc::experimental::Interceptor {
 public:
  ReflectionGuardInterceptor(grpc::experimental::ServerRpcInfo* info, const std::string* token)
      : info_(info), token_(token) {}

  void Intercept(grpc::experimental::InterceptorBatchMethods* methods) override {
    using Hook = grpc::experimental::InterceptionHookPoints;
    if (methods->QueryInterceptionHookPoint(Hook::POST_RECV_INITIAL_METADATA)) {
      denied_ = !CheckBearerToken(*info_->server_context(), *token_).ok();
    }
    if (denied_ && methods->QueryInterceptionHookPoint(Hook::PRE_SEND_MESSAGE)) {
      if (grpc::ByteBuffer* buffer = methods->GetSerializedSendMessage()) {
        const std::string bytes = ReflectionUnauthenticatedResponse();
        grpc::Slice slice(bytes);
        *buffer = grpc::ByteBuffer(&slice, 1);
      }
    }
    if (denied_ && methods->QueryInterceptionHookPoint(Hook::PRE_SEND_STATUS)) {
      methods->ModifySendStatus(
          grpc::Status(grpc::StatusCode::UNAUTHENTICATED,
                       "missing or wrong bearer token in 'authorization' metadata"));
    }
    methods->Proceed();
  }

 private:
  grpc::experimental::ServerRpcInfo* info_;
  const std::string* token_;
  bool denied_ = false;
};

class ReflectionGuardFactory final : public grpc::experimental::ServerInterceptorFactoryInterface {
 public:
  ReflectionGuardFactory(std::string token, std::string prefix)
      : token_(std::move(token)), prefix_(std::move(prefix)) {}
  grpc::experimental::Interceptor* CreateServerInterceptor(
      grpc::experimental::ServerRpcInfo* info) override {
    if (token_.empty() || std::string(info->method()).rfind(prefix_, 0) != 0) return nullptr;
    return new ReflectionGuardInterceptor(info, &token_);  // owned by gRPC
  }

 private:
  const std::string token_;
  const std::string prefix_;
};

}  // namespace

std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface> ReflectionTokenGuard(
    std::string token, std::string method_prefix) {
  return std::make_unique<ReflectionGuardFactory>(std::move(token), std::move(method_prefix));
}

namespace {
class WithoutReflectionOption final : public grpc::ServerBuilderOption {
 public:
  void UpdateArguments(grpc::ChannelArguments*) override {}
  void UpdatePlugins(std::vector<std::unique_ptr<grpc::ServerBuilderPlugin>>* plugins) override {
    plugins->erase(std::remove_if(plugins->begin(), plugins->end(),
                                  [](const auto& plugin) {
                                    return plugin->name() == "proto_server_reflection";
                                  }),
                   plugins->end());
  }
};
}  // namespace

std::unique_ptr<grpc::ServerBuilderOption> WithoutServerReflection() {
  return std::make_unique<WithoutReflectionOption>();
}

StatusOr<std::string> ReadFileToString(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return InvalidArgumentError("cannot read " + path);
  std::ostringstream out;
  out << in.rdbuf();
  return out.str();
}

StatusOr<std::string> ReadBearerToken(const std::string& file, const std::string& env_name) {
  if (!file.empty()) {
    StatusOr<std::string> text = ReadFileToString(file);
    if (!text.ok()) return InvalidArgumentError("--auth-token-file: " + text.status().message());
    std::string token = text->substr(0, text->find('\n'));
    while (!token.empty() && (token.back() == '\r' || token.back() == ' ')) token.pop_back();
    if (token.empty()) return InvalidArgumentError("--auth-token-file: the first line is empty");
    return token;
  }
  const char* env = env_name.empty() ? nullptr : std::getenv(env_name.c_str());
  return std::string(env != nullptr ? env : "");
}

StatusOr<std::shared_ptr<grpc::ServerCredentials>> ServerCredentialsFromFiles(
    const std::string& cert_file, const std::string& key_file, const std::string& client_ca_file) {
  if (cert_file.empty()) {
    if (!key_file.empty() || !client_ca_file.empty()) {
      return InvalidArgumentError("--tls-key and --tls-client-ca need --tls-cert");
    }
    return grpc::InsecureServerCredentials();
  }
  StatusOr<std::string> cert = ReadFileToString(cert_file);
  if (!cert.ok()) return InvalidArgumentError("--tls-cert: " + cert.status().message());
  StatusOr<std::string> key = ReadFileToString(key_file);
  if (!key.ok()) return InvalidArgumentError("--tls-key: " + key.status().message());
  grpc::SslServerCredentialsOptions ssl(GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE);
  ssl.pem_key_cert_pairs.push_back({*key, *cert});
  if (!client_ca_file.empty()) {
    StatusOr<std::string> ca = ReadFileToString(client_ca_file);
    if (!ca.ok()) return InvalidArgumentError("--tls-client-ca: " + ca.status().message());
    ssl.pem_root_certs = *ca;
    ssl.client_certificate_request = GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY;
  }
  return grpc::SslServerCredentials(ssl);
}

grpc::Status CheckBearerToken(const grpc::ServerContextBase& context, const std::string& token) {
  if (token.empty()) return grpc::Status::OK;
  const auto& metadata = context.client_metadata();
  auto it = metadata.find("authorization");
  const std::string given =
      it == metadata.end() ? "" : std::string(it->second.data(), it->second.size());
  if (SameToken(given, "Bearer " + token)) return grpc::Status::OK;
  return grpc::Status(grpc::StatusCode::UNAUTHENTICATED,
                      "missing or wrong bearer token in 'authorization' metadata");
}

grpc::Status ToGrpcStatus(const Status& status) {
  if (status.ok()) return grpc::Status::OK;
  return grpc::Status(static_cast<grpc::StatusCode>(status.code()), status.message());
}

StatusOr<std::pair<std::string, uint16_t>> SplitHostPort(const std::string& address,
                                                         const std::string& flag) {
  const size_t colon = address.rfind(':');
  if (colon == std::string::npos) return InvalidArgumentError(flag + ": expected HOST:PORT");
  char* end = nullptr;
  const std::string port_text = address.substr(colon + 1);
  const long port = std::strtol(port_text.c_str(), &end, 10);
  if (port_text.empty() || *end != '\0' || port < 0 || port > 65535) {
    return InvalidArgumentError(flag + ": bad port in '" + address + "'");
  }
  std::string host = address.substr(0, colon);
  if (host.size() > 2 && host.front() == '[') host = host.substr(1, host.size() - 2);
  return std::make_pair(host, static_cast<uint16_t>(port));
}

StatusOr<std::unique_ptr<HttpServer>> StartMetricsServer(const std::string& address,
                                                         const MetricsRegistry* registry,
                                                         std::function<bool()> healthy) {
  StatusOr<std::pair<std::string, uint16_t>> host_port = SplitHostPort(address, "--metrics-listen");
  if (!host_port.ok()) return host_port.status();
  HttpServerOptions options;
  options.address = host_port->first;
  options.port = host_port->second;
  auto server = std::make_unique<HttpServer>(options);
  AR3L_RETURN_IF_ERROR(MountMetricsAndHealth(server.get(), registry, std::move(healthy)));
  AR3L_RETURN_IF_ERROR(server->Start());
  return server;
}

std::unique_ptr<grpc::Server> StartGrpcServer(const char* component, grpc::ServerBuilder* builder,
                                              const std::string& listen, const int* port,
                                              const char* service_name) {
  std::unique_ptr<grpc::Server> server = builder->BuildAndStart();
  if (!server || *port == 0) {
    LogEvent(component, "error", "listen", "\"address\":" + JsonQuoted(listen));
    return nullptr;
  }
  server->GetHealthCheckService()->SetServingStatus(true);
  server->GetHealthCheckService()->SetServingStatus(service_name, true);
  return server;
}

int StartMetricsEndpoint(const char* component, const std::string& listen,
                         const MetricsRegistry* registry, std::function<bool()> healthy,
                         std::unique_ptr<HttpServer>* http) {
  if (listen == "off") return 0;
  auto started = StartMetricsServer(listen, registry, std::move(healthy));
  if (!started.ok()) {
    LogEvent(component, "error", "metrics_listen",
             "\"error\":" + JsonQuoted(started.status().ToString()));
    return started.status().code() == StatusCode::kInvalidArgument ? 2 : 1;
  }
  *http = std::move(*started);
  return 0;
}

int WritePortFileOrLog(const char* component, const std::string& path, int port) {
  if (path.empty()) return 0;
  Status written = WritePortFile(path, port);
  if (written.ok()) return 0;
  LogEvent(component, "error", "port_file", "\"error\":" + JsonQuoted(written.ToString()));
  return 1;
}

Status WritePortFile(const std::string& path, int port) {
  const std::string temporary = path + ".tmp";
  {
    std::ofstream out(temporary);
    out << port << "\n";
    if (!out) return InternalError("cannot write " + temporary);
  }
  if (std::rename(temporary.c_str(), path.c_str()) != 0) {
    return InternalError("cannot rename " + temporary + " to " + path);
  }
  return Status::Ok();
}

}  // namespace ar3l

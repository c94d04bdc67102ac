#include "services/common/grpc_support.h"

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>

namespace ar3l {
namespace {

bool SameToken(const std::string& a, const std::string& b) {
  if (a.size() != b.size()) return false;
  unsigned char diff = 0;
  for (size_t i = 0; i < a.size(); ++i) diff |= static_cast<unsigned char>(a[i] ^ b[i]);
  return diff == 0;
}

}  // namespace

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

grpc::Status CheckBearerToken(const grpc::ServerContext& context, const std::string& token) {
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

// ar3l-health-probe: asks a gRPC server for its grpc.health.v1 status, once, through the C++
// client (clients/cpp RewardClient::HealthCheck). Works against the reward server and the
// labeler (both serve grpc.health.v1; health is never behind the bearer token).
//
//   ar3l-health-probe ADDRESS [SERVICE] [--timeout-ms N] [--tls-ca PEM] [--tls-name NAME] [-q]
//
// SERVICE "" (the default) is the whole server; "ar3l.v1.RewardService" or
// "ar3l.v1.LabelerService" asks for one service. Prints the status (or the error) on one line.
// Exit codes: 0 SERVING, 1 any other status or an RPC error (unreachable, unknown service,
// deadline), 2 bad usage. Meant for container health checks and scripts.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>

#include "clients/cpp/reward_client.h"

namespace {

constexpr char kUsage[] =
    "usage: ar3l-health-probe ADDRESS [SERVICE] [--timeout-ms N] [--tls-ca PEM] "
    "[--tls-name NAME] [-q]\n"
    "  one grpc.health.v1.Health/Check of SERVICE (default \"\": the whole server) at ADDRESS\n"
    "  --timeout-ms N   deadline of the call (default 3000)\n"
    "  --tls-ca PEM     connect with TLS, trusting this CA (default: plaintext)\n"
    "  --tls-name NAME  expected name in the server certificate (default: the host)\n"
    "  -q               print nothing\n"
    "  exit 0 when SERVING, 1 otherwise (or on an RPC error), 2 on bad usage\n";

const char* StatusName(ar3l::client::ServingStatus status) {
  switch (status) {
    case grpc::health::v1::HealthCheckResponse::SERVING: return "SERVING";
    case grpc::health::v1::HealthCheckResponse::NOT_SERVING: return "NOT_SERVING";
    case grpc::health::v1::HealthCheckResponse::SERVICE_UNKNOWN: return "SERVICE_UNKNOWN";
    default: return "UNKNOWN";
  }
}

bool ReadFile(const std::string& path, std::string* out) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return false;
  std::ostringstream text;
  text << in.rdbuf();
  *out = text.str();
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  std::string address;
  std::string service;
  bool have_service = false;
  long timeout_ms = 3000;
  std::string tls_ca;
  std::string tls_name;
  bool quiet = false;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    const bool has_value = i + 1 < argc;
    if (arg == "-h" || arg == "--help") {
      std::fputs(kUsage, stdout);
      return 0;
    } else if (arg == "--timeout-ms" && has_value) {
      char* end = nullptr;
      timeout_ms = std::strtol(argv[++i], &end, 10);
      if (*end != '\0' || timeout_ms <= 0) {
        std::fputs(kUsage, stderr);
        return 2;
      }
    } else if (arg == "--tls-ca" && has_value) {
      tls_ca = argv[++i];
    } else if (arg == "--tls-name" && has_value) {
      tls_name = argv[++i];
    } else if (arg == "-q") {
      quiet = true;
    } else if (arg.rfind("--", 0) == 0) {
      std::fputs(kUsage, stderr);
      return 2;
    } else if (address.empty()) {
      address = arg;
    } else if (!have_service) {
      service = arg;
      have_service = true;
    } else {
      std::fputs(kUsage, stderr);
      return 2;
    }
  }
  if (address.empty()) {
    std::fputs(kUsage, stderr);
    return 2;
  }

  ar3l::client::ClientOptions options;
  options.default_deadline = std::chrono::milliseconds(timeout_ms);
  if (!tls_ca.empty()) {
    ar3l::client::TlsOptions tls;
    if (!ReadFile(tls_ca, &tls.root_ca_pem)) {
      std::fprintf(stderr, "ar3l-health-probe: cannot read %s\n", tls_ca.c_str());
      return 2;
    }
    tls.server_name_override = tls_name;
    options.tls = tls;
  }
  auto client = ar3l::client::RewardClient::Connect(address, options);
  if (!client.ok()) {
    if (!quiet)
      std::fprintf(stderr, "%s: %s\n", address.c_str(), client.error().ToString().c_str());
    return 2;
  }
  auto status = client->HealthCheck(service);
  const char* what = service.empty() ? "server" : service.c_str();
  if (!status.ok()) {
    if (!quiet) {
      std::fprintf(stdout, "%s %s: %s\n", address.c_str(), what, status.error().ToString().c_str());
    }
    return 1;
  }
  if (!quiet) std::fprintf(stdout, "%s %s: %s\n", address.c_str(), what, StatusName(*status));
  return *status == grpc::health::v1::HealthCheckResponse::SERVING ? 0 : 1;
}

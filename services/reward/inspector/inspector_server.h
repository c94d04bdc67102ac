// The web inspector's HTTP(S) server (docs/inspector.md): the page under /ui/ (built into the
// binary, or read from a folder while developing it) and the JSON API under /api/v1/
// (inspector_api.h). Its own port (--ui-listen), apart from /metrics and /healthz:
//   * it needs what the scrape server deliberately lacks: request bodies (labels), keep-alive
//     (a page refreshing every second fetches several resources), TLS with the server's
//     certificate, a bearer token on every API call;
//   * its handlers read SQLite and encode PNGs, which must not hold up a Prometheus scrape on
//     the metrics server's single thread;
//   * it stays off unless asked for, and binds loopback unless told otherwise.
// cpp-httplib (Debian's libcpp-httplib 0.11) serves it: TLS through OpenSSL, a small thread
// pool, read/write timeouts and a body limit. Its per-read timeout lets a client trickle
// bytes forever on one of the pool's threads; the inspector is for a few people on loopback or
// behind TLS and a token, which is why /metrics keeps its own hardened server.
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include "common/status.h"
#include "services/reward/inspector/inspector_api.h"

namespace ar3l::reward::inspector {

struct InspectorServerOptions {
  std::string address = "127.0.0.1";
  uint16_t port = 0;  // 0: a free port (see InspectorServer::port)
  // TLS when both are set (PEM files, as the gRPC server's --tls-cert / --tls-key).
  std::string tls_cert, tls_key;
  // With TLS: require client certificates signed by this CA (as --tls-client-ca for gRPC).
  std::string tls_client_ca;
  // "" serves the assets built into the binary; a folder serves index.html, app.js and
  // style.css from it, read at each request (for working on the page without rebuilding).
  std::string assets_dir;
  int threads = 4;
  size_t max_body_bytes = 64 * 1024;
};

class InspectorServer {
 public:
  InspectorServer(InspectorServerOptions options, const InspectorApi* api);
  ~InspectorServer();  // Stop()
  InspectorServer(const InspectorServer&) = delete;
  InspectorServer& operator=(const InspectorServer&) = delete;

  // Binds and starts serving on a thread of its own. UNAVAILABLE when the address cannot be
  // bound, INVALID_ARGUMENT when the TLS files do not load.
  Status Start();
  void Stop();  // idempotent
  uint16_t port() const { return port_; }

 private:
  class Impl;
  std::unique_ptr<Impl> impl_;
  uint16_t port_ = 0;
};

// "HOST:PORT", "[IPv6]:PORT" or "PORT" (loopback) -> address and port; INVALID_ARGUMENT else.
StatusOr<std::pair<std::string, uint16_t>> ParseListenAddress(const std::string& text);

}  // namespace ar3l::reward::inspector

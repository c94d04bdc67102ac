// The metrics/health HTTP server's request parsing (services/server_support/http_server.cc): our
// own HTTP/1.1 code, facing whatever reaches the metrics port.
//
// Input: a first byte picking the mode, then the bytes a client sends:
//   'P' <head>    ParseHttpRequestHead(head) (the head without its blank line)
//   'S' <bytes>   the bytes (after fuzz::Expand) sent to a real HttpServer on a loopback port (GET
//   /healthz and
//                 /metrics mounted), its answer read back: FindHeadEnd, the early 400 of a
//                 bad request line, the 431 limit, then ParseHttpRequestHead and dispatch
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <memory>

#include "common/metrics.h"
#include "services/server_support/http_server.h"
#include "tests/fuzz/fuzz_support.h"

using namespace ar3l;

namespace {

bool IsLowerToken(const std::string& s) {
  return !s.empty() && std::none_of(s.begin(), s.end(), [](unsigned char c) {
    return std::isupper(c) || c <= ' ' || c == ':' || c >= 0x7f;
  });
}

void CheckParsed(std::string_view head) {
  const StatusOr<HttpRequest> request = ParseHttpRequestHead(head);
  if (!request.ok()) {
    FUZZ_CHECK(request.status().code() == StatusCode::kInvalidArgument ||
               request.status().code() == StatusCode::kUnimplemented);
    return;
  }
  FUZZ_CHECK(!request->method.empty() && !request->target.empty());
  FUZZ_CHECK(request->version_minor == 0 || request->version_minor == 1);
  FUZZ_CHECK(!request->path.empty() && (request->path[0] == '/' || request->path == "*"));
  FUZZ_CHECK(request->path.find('?') == std::string::npos);
  for (const auto& [name, value] : request->headers) {
    FUZZ_CHECK(IsLowerToken(name));
    FUZZ_CHECK(value.find_first_of("\r\n") == std::string::npos);
    FUZZ_CHECK(value.empty() || (value.front() != ' ' && value.front() != '\t' &&
                                 value.back() != ' ' && value.back() != '\t'));
  }
  if (request->version_minor == 1) FUZZ_CHECK(request->Header("host") != nullptr);
  // Written out again, it parses to the same request.
  std::string again = request->method + " " + request->target + " HTTP/1." +
                      std::to_string(request->version_minor) + "\r\n";
  for (const auto& [name, value] : request->headers) again += name + ": " + value + "\r\n";
  const StatusOr<HttpRequest> reparsed = ParseHttpRequestHead(again);
  FUZZ_CHECK(reparsed.ok());
  FUZZ_CHECK(reparsed->method == request->method && reparsed->path == request->path &&
             reparsed->query == request->query && reparsed->headers == request->headers);
}

struct Server {
  MetricsRegistry registry;
  std::unique_ptr<HttpServer> http;
  uint16_t port = 0;
};

Server* StartServer() {
  auto* server = new Server;  // lives as long as the process
  HttpServerOptions options;
  options.address = "127.0.0.1";
  options.read_timeout = std::chrono::milliseconds(2000);
  options.write_timeout = std::chrono::milliseconds(2000);
  server->http = std::make_unique<HttpServer>(options);
  FUZZ_CHECK(MountMetricsAndHealth(server->http.get(), &server->registry).ok());
  FUZZ_CHECK(server->http->Start().ok());
  server->port = server->http->port();
  return server;
}

// Sends `bytes`, half-closes, and returns what came back (empty when the connection broke).
std::string Exchange(uint16_t port, std::string_view bytes) {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  FUZZ_CHECK(fd >= 0);
  timeval timeout{5, 0};
  ::setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof(timeout));
  ::setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &timeout, sizeof(timeout));
  // Each exchange leaves a TIME_WAIT entry for its (source, destination) pair for 60 s: at
  // ~2,000 exchanges a second one source address runs out of its ~28,000 ephemeral ports
  // within the smoke run (connect fails with EADDRNOTAVAIL; it did in CI). Loopback is a /8,
  // so the exchanges take turns over 250 source addresses.
  static uint32_t exchanges = 0;
  sockaddr_in source{};
  source.sin_family = AF_INET;
  source.sin_addr.s_addr = htonl((127u << 24) | (2u + exchanges++ % 250u));
  FUZZ_CHECK(::bind(fd, reinterpret_cast<sockaddr*>(&source), sizeof(source)) == 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_port = htons(port);
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  FUZZ_CHECK(::connect(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)) == 0);
  size_t sent = 0;
  while (sent < bytes.size()) {
    const ssize_t n = ::send(fd, bytes.data() + sent, bytes.size() - sent, MSG_NOSIGNAL);
    if (n <= 0) break;  // the server answered (431) and stopped reading
    sent += static_cast<size_t>(n);
  }
  ::shutdown(fd, SHUT_WR);
  std::string answer;
  char chunk[4096];
  for (;;) {
    const ssize_t n = ::recv(fd, chunk, sizeof(chunk), 0);
    if (n <= 0) break;
    answer.append(chunk, static_cast<size_t>(n));
  }
  ::close(fd);
  return answer;
}

void CheckServed(std::string_view bytes) {
  static Server* server = StartServer();
  const std::string answer = Exchange(server->port, bytes);
  if (answer.empty()) return;  // nothing sent (the server closes an empty connection silently)
  FUZZ_CHECK(answer.rfind("HTTP/1.1 ", 0) == 0 && answer.size() >= 12);
  const int status = std::atoi(answer.substr(9, 3).c_str());
  FUZZ_CHECK(status == 200 || status == 400 || status == 404 || status == 405 || status == 408 ||
             status == 431 || status == 505);
  FUZZ_CHECK(answer.find("\r\n\r\n") != std::string::npos);
  // A complete head within the limit gets the verdict of the parser.
  const std::string text(bytes);
  size_t end = std::string::npos, total = 0;
  for (size_t i = text.find('\n'); i != std::string::npos; i = text.find('\n', i + 1)) {
    if (i + 1 < text.size() && text[i + 1] == '\n') {
      end = i, total = i + 2;
      break;
    }
    if (i + 2 < text.size() && text[i + 1] == '\r' && text[i + 2] == '\n') {
      end = i, total = i + 3;
      break;
    }
  }
  if (end == std::string::npos || total > HttpServerOptions{}.max_header_bytes) return;
  const bool parsed = ParseHttpRequestHead(std::string_view(text).substr(0, end)).ok();
  if (parsed) {
    FUZZ_CHECK(status == 200 || status == 404 || status == 405);
  } else {
    FUZZ_CHECK(status == 400 || status == 505);
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return -1;
  const std::string_view input = fuzz::AsText(data + 1, size - 1);
  switch (data[0]) {
    case 'P': CheckParsed(input); break;
    case 'S': CheckServed(fuzz::Expand(input, size_t(64) << 10)); break;
    default: return -1;
  }
  return 0;
}

// A minimal HTTP/1.1 server for /metrics and /healthz: GET (and HEAD) handlers by exact path,
// one connection per request ("Connection: close"). One thread accepts and serves every
// connection through poll() on non-blocking sockets, so a silent or slow client never blocks
// the others; it holds one slot until its deadline, or until a new connection needs the slot
// (see max_connections): connections trickling bytes (slowloris) cannot keep a scrape out.
// Handlers run on that thread: keep them quick (rendering metrics is).
//
// Answers: the handler's response; 404 unknown path; 405 (with Allow) other methods on a known
// path; 400 malformed request or missing Host on HTTP/1.1; 431 headers over the limit; 408
// request not complete before the read timeout; 503 (best effort) a connection still sending
// its request when evicted for a new one; 505 an HTTP version other than 1.0/1.1; 500 a
// handler that threw or returned an invalid response.
//
// Ours rather than civetweb (1.15) or cpp-httplib (0.11.4): both serve a connection per thread
// of a fixed pool and evict nothing, so slow clients keep a scrape waiting; neither answers 431
// (oversized heads get 400) or 408 (civetweb closes a silent client and answers a late one 400;
// cpp-httplib's timeout is per read, so a client trickling bytes is served whenever it is done).
#pragma once

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "common/status.h"

namespace ar3l {

class MetricsRegistry;

struct HttpRequest {
  std::string method;     // as sent, e.g. "GET"
  std::string target;     // as sent, e.g. "/metrics?x=1" (absolute-form keeps scheme and host)
  std::string path;       // the target's path, without the query: "/metrics"
  std::string query;      // after '?', without it; empty if none
  int version_minor = 1;  // HTTP/1.<minor>
  // In arrival order; names lower-cased, values with surrounding blanks removed.
  std::vector<std::pair<std::string, std::string>> headers;

  // The first header of that (lower-case) name, or nullptr.
  const std::string* Header(std::string_view lower_case_name) const;
};

struct HttpResponse {
  int status = 200;                                        // 100..599
  std::string content_type = "text/plain; charset=utf-8";  // no CR or LF
  std::string body;
};

using HttpHandler = std::function<HttpResponse(const HttpRequest&)>;

struct HttpServerOptions {
  std::string address = "127.0.0.1";   // numeric IPv4/IPv6 or a host name; "0.0.0.0" = any
  uint16_t port = 0;                   // 0 = a free port, see HttpServer::port()
  size_t max_header_bytes = 8 * 1024;  // request line + headers + blank line
  // The request head deadline: from accept to the end of the headers, a total that bytes
  // trickling in do not extend (-> 408). Then write_timeout for writing the response.
  std::chrono::milliseconds read_timeout{5000};
  std::chrono::milliseconds write_timeout{5000};
  // Connections served at once. When all are taken, a new connection replaces the oldest one
  // lingering after its response, else the oldest still reading its request head (-> 503):
  // 300 connections trickling a byte every 250 ms delay a scrape by under 5 ms (they made it
  // wait seconds when new connections queued behind them). A connection is only pushed out
  // before its request is read if about max_connections newer ones arrive first. Only when
  // every slot is writing a response do new connections wait in the listen backlog.
  size_t max_connections = 64;
  int listen_backlog = 64;
};

class HttpServer {
 public:
  explicit HttpServer(HttpServerOptions options = {});
  ~HttpServer();  // Stop()
  HttpServer(const HttpServer&) = delete;
  HttpServer& operator=(const HttpServer&) = delete;

  // Registers the handler of GET/HEAD `path` (exact match, query ignored). Before Start()
  // only (FAILED_PRECONDITION after); the path must start with '/' (INVALID_ARGUMENT);
  // ALREADY_EXISTS if taken.
  Status Handle(const std::string& path, HttpHandler handler);

  // Binds, listens and starts the serving thread. UNAVAILABLE if the address cannot be
  // resolved or bound; FAILED_PRECONDITION if already started (a stopped server does not
  // restart).
  Status Start();

  // Stops accepting, closes connections still reading their request, lets responses being
  // written finish (within write_timeout), and joins the thread. Idempotent, thread-safe.
  void Stop();

  // The bound port once Start() succeeded (the chosen one when options.port was 0), else 0.
  uint16_t port() const;

 private:
  class Impl;
  std::unique_ptr<Impl> impl_;
};

// Mounts GET /metrics (registry->RenderText(), kPrometheusTextContentType) and GET /healthz
// (200 "ok\n", or 503 "unhealthy\n" when `healthy` returns false; always 200 without it).
// `registry` must outlive the server.
Status MountMetricsAndHealth(HttpServer* server, const MetricsRegistry* registry,
                             std::function<bool()> healthy = nullptr);

// Parses the request line and headers: `head` is everything before the blank line (its
// line ends may be CRLF or LF). INVALID_ARGUMENT (-> 400) for anything malformed, including
// a missing Host on HTTP/1.1; UNIMPLEMENTED (-> 505) for a version other than HTTP/1.0/1.1.
// Exposed for the tests.
StatusOr<HttpRequest> ParseHttpRequestHead(std::string_view head);

// "200 OK", "404 Not Found", ...; "<code> Status" for codes without a phrase here.
std::string HttpStatusLine(int status);

}  // namespace ar3l

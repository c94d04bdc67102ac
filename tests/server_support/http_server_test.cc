#include "services/server_support/http_server.h"

#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <random>
#include <stdexcept>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "common/metrics.h"

namespace ar3l {
namespace {

using std::chrono::milliseconds;
using Clock = std::chrono::steady_clock;

// ---- a tiny raw-socket client ----------------------------------------------------------------

// A connected TCP socket to 127.0.0.1:port, closed on destruction. Reads time out after
// `receive_timeout` so a test never hangs.
class RawClient {
 public:
  explicit RawClient(uint16_t port, milliseconds receive_timeout = milliseconds(5000)) {
    fd_ = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    timeval tv{};
    tv.tv_sec = receive_timeout.count() / 1000;
    tv.tv_usec = (receive_timeout.count() % 1000) * 1000;
    ::setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_port = htons(port);
    address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    connected_ = ::connect(fd_, reinterpret_cast<sockaddr*>(&address), sizeof(address)) == 0;
  }
  ~RawClient() {
    if (fd_ >= 0) ::close(fd_);
  }
  RawClient(const RawClient&) = delete;
  RawClient& operator=(const RawClient&) = delete;

  bool connected() const { return connected_; }
  bool Send(const std::string& bytes) {
    size_t sent = 0;
    while (sent < bytes.size()) {
      const ssize_t n = ::send(fd_, bytes.data() + sent, bytes.size() - sent, MSG_NOSIGNAL);
      if (n <= 0) return false;
      sent += static_cast<size_t>(n);
    }
    return true;
  }
  void ShutdownWrite() { ::shutdown(fd_, SHUT_WR); }
  // Whether the server has sent something (or closed) by now.
  bool Readable() {
    pollfd entry{fd_, POLLIN, 0};
    return ::poll(&entry, 1, 0) > 0;
  }
  // Everything until the server closes (or the receive timeout).
  std::string ReadAll() {
    std::string out;
    char buffer[4096];
    for (;;) {
      const ssize_t n = ::recv(fd_, buffer, sizeof(buffer), 0);
      if (n <= 0) break;
      out.append(buffer, static_cast<size_t>(n));
    }
    return out;
  }

 private:
  int fd_ = -1;
  bool connected_ = false;
};

std::string Exchange(uint16_t port, const std::string& request) {
  RawClient client(port);
  if (!client.connected() || !client.Send(request)) return "";
  return client.ReadAll();
}

std::string Get(uint16_t port, const std::string& path) {
  return Exchange(port, "GET " + path + " HTTP/1.1\r\nHost: localhost\r\n\r\n");
}

// The status code of a raw response, or -1.
int StatusOf(const std::string& response) {
  if (response.rfind("HTTP/1.1 ", 0) != 0 || response.size() < 12) return -1;
  return std::stoi(response.substr(9, 3));
}

std::string BodyOf(const std::string& response) {
  const size_t end = response.find("\r\n\r\n");
  return end == std::string::npos ? "" : response.substr(end + 4);
}

// The value of a response header (case-sensitive name as we send it), or "".
std::string HeaderOf(const std::string& response, const std::string& name) {
  const std::string head = response.substr(0, response.find("\r\n\r\n"));
  const size_t at = head.find("\r\n" + name + ": ");
  if (at == std::string::npos) return "";
  const size_t begin = at + name.size() + 4;
  return head.substr(begin, head.find("\r\n", begin) - begin);
}

// A slowloris attack: `count` connections that each send one byte of a never-ending request
// head every `interval`. Like the real tools, it reconnects (at its next tick) whatever the
// server closed, so it keeps `count` connections open or in the server's backlog.
class Slowloris {
 public:
  Slowloris(uint16_t port, int count, milliseconds interval)
      : port_(port), interval_(interval), sockets_(count) {
    thread_ = std::thread([this] { Run(); });
  }
  ~Slowloris() {
    stop_.store(true);
    thread_.join();
    for (const Socket& socket : sockets_) {
      if (socket.fd >= 0) ::close(socket.fd);
    }
  }
  Slowloris(const Slowloris&) = delete;
  Slowloris& operator=(const Slowloris&) = delete;

  // Bytes sent so far, one per connection and tick (a sign the attack is under way).
  int bytes_sent() const { return bytes_sent_.load(); }
  // Connections the server closed (and we reopened).
  int reconnects() const { return reconnects_.load(); }

 private:
  struct Socket {
    int fd = -1;
    size_t sent = 0;
  };

  void Run() {
    while (!stop_.load()) {
      for (Socket& socket : sockets_) Tick(&socket);
      std::this_thread::sleep_for(interval_);
    }
  }

  void Tick(Socket* socket) {
    if (socket->fd < 0) {
      socket->fd = ::socket(AF_INET, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
      sockaddr_in address{};
      address.sin_family = AF_INET;
      address.sin_port = htons(port_);
      address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
      ::connect(socket->fd, reinterpret_cast<sockaddr*>(&address), sizeof(address));
      socket->sent = 0;
      return;
    }
    char buffer[512];
    const ssize_t got = ::recv(socket->fd, buffer, sizeof(buffer), 0);
    const bool answered_or_closed =
        got >= 0 || (errno != EAGAIN && errno != EWOULDBLOCK && errno != ENOTCONN);
    static const std::string kHead = "GET /metrics HTTP/1.1\r\nHost: a\r\nX-Padding: ";
    const char byte = socket->sent < kHead.size() ? kHead[socket->sent] : 'a';
    if (!answered_or_closed && ::send(socket->fd, &byte, 1, MSG_NOSIGNAL) == 1) {
      ++socket->sent;
      ++bytes_sent_;
      return;
    }
    if (answered_or_closed || (errno != EAGAIN && errno != ENOTCONN)) {
      ::close(socket->fd);  // reopened at the next tick
      socket->fd = -1;
      ++reconnects_;
    }
  }

  const uint16_t port_;
  const milliseconds interval_;
  std::vector<Socket> sockets_;
  std::atomic<bool> stop_{false};
  std::atomic<int> bytes_sent_{0};
  std::atomic<int> reconnects_{0};
  std::thread thread_;
};

HttpServerOptions FastOptions() {
  HttpServerOptions options;
  options.read_timeout = milliseconds(300);
  options.write_timeout = milliseconds(1000);
  return options;
}

// ---- request parsing -------------------------------------------------------------------------

TEST(ParseHttpRequestHeadTest, ParsesRequestLineAndHeaders) {
  auto request = ParseHttpRequestHead(
      "GET /metrics?name[]=x HTTP/1.1\r\nHost: localhost:9090\r\nAccept:  text/plain \r\n"
      "X-Empty:\r\nUser-Agent: Prometheus/2.48");
  ASSERT_TRUE(request.ok()) << request.status().ToString();
  EXPECT_EQ(request->method, "GET");
  EXPECT_EQ(request->target, "/metrics?name[]=x");
  EXPECT_EQ(request->path, "/metrics");
  EXPECT_EQ(request->query, "name[]=x");
  EXPECT_EQ(request->version_minor, 1);
  ASSERT_EQ(request->headers.size(), 4u);
  EXPECT_EQ(*request->Header("host"), "localhost:9090");
  EXPECT_EQ(*request->Header("accept"), "text/plain");
  EXPECT_EQ(*request->Header("x-empty"), "");
  EXPECT_EQ(*request->Header("user-agent"), "Prometheus/2.48");
  EXPECT_EQ(request->Header("missing"), nullptr);
}

TEST(ParseHttpRequestHeadTest, AcceptsLfLineEndsHttp10AndAbsoluteForm) {
  auto lf = ParseHttpRequestHead("\r\nGET /healthz HTTP/1.1\nHost: a");
  ASSERT_TRUE(lf.ok()) << lf.status().ToString();
  EXPECT_EQ(lf->path, "/healthz");
  auto http10 = ParseHttpRequestHead("GET / HTTP/1.0");  // no Host needed
  ASSERT_TRUE(http10.ok()) << http10.status().ToString();
  EXPECT_EQ(http10->version_minor, 0);
  auto absolute = ParseHttpRequestHead("GET http://example.com:80/metrics?a HTTP/1.1\r\nHost: b");
  ASSERT_TRUE(absolute.ok()) << absolute.status().ToString();
  EXPECT_EQ(absolute->path, "/metrics");
  EXPECT_EQ(absolute->query, "a");
  auto bare = ParseHttpRequestHead("GET HTTP://example.com HTTP/1.1\r\nHost: b");
  ASSERT_TRUE(bare.ok()) << bare.status().ToString();
  EXPECT_EQ(bare->path, "/");
}

TEST(ParseHttpRequestHeadTest, RejectsMalformed) {
  const std::vector<std::string> heads = {
      "",
      "\r\n",
      "GET",
      "GET /",
      "GET / HTTP/1.1 extra\r\nHost: a",
      "GET  / HTTP/1.1\r\nHost: a",
      "GET /\t HTTP/1.1\r\nHost: a",
      "G(T / HTTP/1.1\r\nHost: a",
      "GET metrics HTTP/1.1\r\nHost: a",
      "GET /a\x01 HTTP/1.1\r\nHost: a",
      "GET /caf\xc3\xa9 HTTP/1.1\r\nHost: a",
      "GET / HTTP/1.1",  // no Host
      "GET / HTTP/1.1\r\nHost: a\r\nHost: b",
      "GET / HTTP/1.1\r\nHost: a\r\nNo colon",
      "GET / HTTP/1.1\r\nHost: a\r\nBad Name: x",
      "GET / HTTP/1.1\r\nHost: a\r\n: x",
      "GET / HTTP/1.1\r\nHost: a\r\nX: a\x01z",
      "GET / HTTP/1.1\r\nHost: a\r\nX: a\rz",
      "GET / HTTP/1.1\r\nHost: a\r\n folded",
      "GET / HTTP/1.1\r\nHost: a\r\n\r\nX: after blank",
      "GET / HTTP/1.x\r\nHost: a",
      "GET / http/1.1\r\nHost: a",
      "GET / HTTP/11\r\nHost: a",
      "GET http://host?q HTTP/1.1\r\nHost: a",
      std::string("GET / HTTP/1.1\r\nHost: a\0b", 26),
  };
  for (const std::string& head : heads) {
    EXPECT_EQ(ParseHttpRequestHead(head).status().code(), StatusCode::kInvalidArgument) << head;
  }
}

TEST(ParseHttpRequestHeadTest, UnsupportedVersionIsUnimplemented) {
  for (const char* head :
       {"GET / HTTP/2.0\r\nHost: a", "GET / HTTP/1.2\r\nHost: a", "GET / HTTP/0.9"}) {
    EXPECT_EQ(ParseHttpRequestHead(head).status().code(), StatusCode::kUnimplemented) << head;
  }
}

TEST(ParseHttpRequestHeadTest, RandomBytesNeverCrash) {
  std::mt19937 rng(7);
  const std::string valid = "GET /metrics?x=1 HTTP/1.1\r\nHost: localhost\r\nAccept: */*";
  for (int i = 0; i < 20000; ++i) {
    std::string head;
    if (i % 2 == 0) {
      head.resize(rng() % 64);
      for (char& c : head) c = static_cast<char>(rng());
    } else {
      head = valid;
      for (int k = 0; k < 3; ++k) head[rng() % head.size()] = static_cast<char>(rng());
    }
    const StatusOr<HttpRequest> request = ParseHttpRequestHead(head);
    if (request.ok()) {
      EXPECT_FALSE(request->method.empty());
    }
  }
}

TEST(HttpStatusLineTest, KnownAndUnknownCodes) {
  EXPECT_EQ(HttpStatusLine(200), "200 OK");
  EXPECT_EQ(HttpStatusLine(431), "431 Request Header Fields Too Large");
  EXPECT_EQ(HttpStatusLine(418), "418 Status");
}

// ---- the server ------------------------------------------------------------------------------

class HttpServerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    auto requests = registry_.AddCounter("requests_total", "Requests.", {"rpc"});
    ASSERT_TRUE(requests.ok());
    (*requests)->WithLabels({"ComputeRewards"}).Increment(3);
    auto latency = registry_.AddHistogram("latency_seconds", "Latency.", {0.01, 0.1});
    ASSERT_TRUE(latency.ok());
    (*latency)->WithLabels({}).Observe(0.05);
  }

  // Starts a server with /metrics, /healthz and the test's extra handlers.
  void StartServer(HttpServerOptions options = FastOptions()) {
    server_ = std::make_unique<HttpServer>(std::move(options));
    ASSERT_TRUE(
        MountMetricsAndHealth(server_.get(), &registry_, [this] { return healthy_.load(); }).ok());
    ASSERT_TRUE(
        server_
            ->Handle("/throw",
                     [](const HttpRequest&) -> HttpResponse { throw std::runtime_error("boom"); })
            .ok());
    ASSERT_TRUE(server_
                    ->Handle("/bad-response",
                             [](const HttpRequest&) {
                               return HttpResponse{200, "text/plain\r\nX-Injected: 1", "x"};
                             })
                    .ok());
    ASSERT_TRUE(server_
                    ->Handle("/big",
                             [](const HttpRequest&) {
                               return HttpResponse{200, "text/plain", std::string(16 << 20, 'x')};
                             })
                    .ok());
    ASSERT_TRUE(
        server_
            ->Handle("/echo",
                     [](const HttpRequest& request) {
                       return HttpResponse{200, "text/plain", request.method + " " + request.query};
                     })
            .ok());
    const Status status = server_->Start();
    ASSERT_TRUE(status.ok()) << status.ToString();
    ASSERT_NE(server_->port(), 0);
  }

  uint16_t port() const { return server_->port(); }

  MetricsRegistry registry_;
  std::atomic<bool> healthy_{true};
  std::unique_ptr<HttpServer> server_;
};

TEST_F(HttpServerTest, GetMetricsReturnsTheRegistryText) {
  StartServer();
  const std::string response = Get(port(), "/metrics");
  EXPECT_EQ(StatusOf(response), 200) << response;
  EXPECT_EQ(HeaderOf(response, "Content-Type"), "text/plain; version=0.0.4; charset=utf-8");
  EXPECT_EQ(HeaderOf(response, "Connection"), "close");
  const std::string body = BodyOf(response);
  EXPECT_EQ(HeaderOf(response, "Content-Length"), std::to_string(body.size()));
  EXPECT_EQ(body, registry_.RenderText());
  EXPECT_NE(body.find("requests_total{rpc=\"ComputeRewards\"} 3\n"), std::string::npos);
}

TEST_F(HttpServerTest, HealthzFollowsTheCallback) {
  StartServer();
  const std::string ok = Get(port(), "/healthz");
  EXPECT_EQ(StatusOf(ok), 200);
  EXPECT_EQ(BodyOf(ok), "ok\n");
  healthy_.store(false);
  const std::string unhealthy = Get(port(), "/healthz");
  EXPECT_EQ(StatusOf(unhealthy), 503);
  EXPECT_EQ(BodyOf(unhealthy), "unhealthy\n");
}

TEST_F(HttpServerTest, QueryIsIgnoredForRoutingAndPassedToTheHandler) {
  StartServer();
  const std::string response = Get(port(), "/echo?a=1");
  EXPECT_EQ(StatusOf(response), 200);
  EXPECT_EQ(BodyOf(response), "GET a=1");
}

TEST_F(HttpServerTest, UnknownPathIs404) {
  StartServer();
  EXPECT_EQ(StatusOf(Get(port(), "/nope")), 404);
  EXPECT_EQ(StatusOf(Get(port(), "/metrics/")), 404);
  EXPECT_EQ(StatusOf(Exchange(port(), "POST /nope HTTP/1.1\r\nHost: a\r\n\r\n")), 404);
}

TEST_F(HttpServerTest, NonGetIs405WithAllow) {
  StartServer();
  for (const char* method : {"POST", "PUT", "DELETE", "OPTIONS", "PATCH", "get"}) {
    const std::string response =
        Exchange(port(), std::string(method) +
                             " /metrics HTTP/1.1\r\nHost: a\r\nContent-Length: 5\r\n\r\nhello");
    EXPECT_EQ(StatusOf(response), 405) << method << ": " << response;
    EXPECT_EQ(HeaderOf(response, "Allow"), "GET, HEAD");
  }
}

TEST_F(HttpServerTest, HeadHasHeadersButNoBody) {
  StartServer();
  const std::string response = Exchange(port(), "HEAD /metrics HTTP/1.1\r\nHost: a\r\n\r\n");
  EXPECT_EQ(StatusOf(response), 200);
  EXPECT_EQ(HeaderOf(response, "Content-Length"), std::to_string(registry_.RenderText().size()));
  EXPECT_EQ(BodyOf(response), "");
  const std::string missing = Exchange(port(), "HEAD /nope HTTP/1.1\r\nHost: a\r\n\r\n");
  EXPECT_EQ(StatusOf(missing), 404);
  EXPECT_EQ(HeaderOf(missing, "Content-Length"), "14");  // "404 Not Found\n"
  EXPECT_EQ(BodyOf(missing), "");
}

TEST_F(HttpServerTest, MalformedRequestIs400) {
  StartServer();
  const std::vector<std::string> requests = {
      "garbage\r\n\r\n",
      "GET /metrics HTTP/1.1\r\n\r\n",  // no Host
      "GET /metrics HTTP/1.1\r\nHost: a\r\nBad Header\r\n\r\n",
      std::string("\0\1\2\3\n", 5),  // rejected on the request line, no blank line needed
      "GET /metrics\r\nHost: a\r\n\r\n",
  };
  for (const std::string& request : requests) {
    const std::string response = Exchange(port(), request);
    EXPECT_EQ(StatusOf(response), 400) << request << " -> " << response;
  }
  EXPECT_EQ(StatusOf(Exchange(port(), "GET /metrics HTTP/2.0\r\nHost: a\r\n\r\n")), 505);
}

TEST_F(HttpServerTest, IncompleteRequestThenEofIs400) {
  StartServer();
  RawClient client(port());
  ASSERT_TRUE(client.Send("GET /metrics HTTP/1.1\r\nHost: a\r\n"));
  client.ShutdownWrite();
  EXPECT_EQ(StatusOf(client.ReadAll()), 400);
}

TEST_F(HttpServerTest, OversizedHeadersAre431) {
  StartServer();
  const std::string big =
      "GET /metrics HTTP/1.1\r\nHost: a\r\nX-Big: " + std::string(9000, 'x') + "\r\n\r\n";
  EXPECT_EQ(StatusOf(Exchange(port(), big)), 431);
  // Just under the limit is fine.
  const std::string request = "GET /metrics HTTP/1.1\r\nHost: a\r\nX-Big: ";
  const std::string fits = request + std::string(8192 - request.size() - 4, 'x') + "\r\n\r\n";
  ASSERT_EQ(fits.size(), 8192u);
  EXPECT_EQ(StatusOf(Exchange(port(), fits)), 200);
}

TEST_F(HttpServerTest, HandlerFailuresAre500) {
  StartServer();
  EXPECT_EQ(StatusOf(Get(port(), "/throw")), 500);
  const std::string injected = Get(port(), "/bad-response");
  EXPECT_EQ(StatusOf(injected), 500);
  EXPECT_EQ(injected.find("X-Injected"), std::string::npos);
}

TEST_F(HttpServerTest, SilentClientTimesOutWithoutBlockingOthers) {
  StartServer();  // read timeout 300 ms
  const auto start = Clock::now();
  RawClient silent(port());
  ASSERT_TRUE(silent.connected());
  std::string silent_response;
  std::thread reader([&] { silent_response = silent.ReadAll(); });

  std::this_thread::sleep_for(milliseconds(50));
  const auto others_start = Clock::now();
  for (int i = 0; i < 5; ++i) EXPECT_EQ(StatusOf(Get(port(), "/healthz")), 200);
  EXPECT_LT(Clock::now() - others_start, milliseconds(250));  // did not wait for the silent one

  reader.join();
  const auto elapsed = Clock::now() - start;
  EXPECT_EQ(StatusOf(silent_response), 408);
  EXPECT_GE(elapsed, milliseconds(290));
  EXPECT_LT(elapsed, milliseconds(3000));
}

TEST_F(HttpServerTest, TricklingClientIsCutAtTheDeadline) {
  StartServer();  // the 300 ms read timeout is a total, not per read
  RawClient client(port());
  const auto start = Clock::now();
  const std::string request = "GET /metrics HTTP/1.1\r\nHost: a\r\n\r\n";  // 1.3 s at 40 ms/byte
  for (size_t i = 0; i < request.size() && !client.Readable(); ++i) {
    ASSERT_TRUE(client.Send(request.substr(i, 1)));
    std::this_thread::sleep_for(milliseconds(40));
  }
  EXPECT_EQ(StatusOf(client.ReadAll()), 408);
  EXPECT_LT(Clock::now() - start, milliseconds(1000));
}

TEST_F(HttpServerTest, WhenFullANewConnectionEvictsTheOldestStillReading) {
  HttpServerOptions options = FastOptions();
  options.max_connections = 2;
  options.read_timeout = milliseconds(5000);  // only eviction frees a slot in this test
  StartServer(options);
  RawClient oldest(port());
  ASSERT_TRUE(oldest.connected());
  std::this_thread::sleep_for(milliseconds(50));  // accepted in that order
  RawClient newer(port());
  ASSERT_TRUE(newer.connected());
  ASSERT_TRUE(newer.Send("GET /metrics HTTP/1.1\r\n"));  // half a request
  std::this_thread::sleep_for(milliseconds(50));

  const auto start = Clock::now();
  EXPECT_EQ(StatusOf(Get(port(), "/healthz")), 200);
  EXPECT_LT(Clock::now() - start, milliseconds(250));  // not after a 5 s read timeout
  EXPECT_EQ(StatusOf(oldest.ReadAll()), 503);
  EXPECT_FALSE(newer.Readable());  // still being read
  ASSERT_TRUE(newer.Send("Host: a\r\n\r\n"));
  EXPECT_EQ(StatusOf(newer.ReadAll()), 200);
}

TEST_F(HttpServerTest, AResponseBeingWrittenIsNotEvicted) {
  HttpServerOptions options = FastOptions();  // write timeout 1 s
  options.max_connections = 1;
  StartServer(options);
  RawClient stalled(port());  // asks for more than the socket buffers hold and never reads
  ASSERT_TRUE(stalled.Send("GET /big HTTP/1.1\r\nHost: a\r\n\r\n"));
  std::this_thread::sleep_for(milliseconds(100));
  const auto start = Clock::now();
  EXPECT_EQ(StatusOf(Get(port(), "/healthz")), 200);  // waited in the backlog
  EXPECT_GE(Clock::now() - start, milliseconds(700));
  EXPECT_EQ(StatusOf(stalled.ReadAll()), 200);  // what was written before the timeout
}

// Issue item 7: 300 connections trickling bytes took every slot and /metrics went unanswered
// for 30 s (here: 3 s and more). A new connection now takes the slot of the oldest one still
// reading its head, so a scrape is answered at once.
TEST_F(HttpServerTest, ScrapesAreAnsweredDuringASlowlorisAttack) {
  HttpServerOptions options = FastOptions();
  options.read_timeout = milliseconds(2000);  // each trickler would hold its slot for 2 s
  options.max_connections = 64;
  options.listen_backlog = 64;
  StartServer(options);
  Slowloris attack(port(), 300, milliseconds(250));
  std::this_thread::sleep_for(milliseconds(1000));  // 4 ticks: every slot taken
  const int sent_before = attack.bytes_sent();
  ASSERT_GE(sent_before, 100) << "the attack did not get going";
  for (int i = 0; i < 3; ++i) {
    const auto start = Clock::now();
    RawClient scrape(port(), milliseconds(3000));
    ASSERT_TRUE(scrape.connected());
    ASSERT_TRUE(scrape.Send("GET /metrics HTTP/1.1\r\nHost: localhost\r\n\r\n"));
    const std::string response = scrape.ReadAll();
    const auto elapsed_ms = std::chrono::duration_cast<milliseconds>(Clock::now() - start).count();
    EXPECT_EQ(StatusOf(response), 200) << "scrape " << i << ": " << response;
    ASSERT_LT(elapsed_ms, 1500) << "scrape " << i << " (the attack reconnected "
                                << attack.reconnects() << " times)";
    std::this_thread::sleep_for(milliseconds(300));
  }
  EXPECT_GT(attack.bytes_sent(), sent_before + 100) << "the attack stopped";
}

TEST_F(HttpServerTest, ConcurrentClientsAllServed) {
  StartServer();
  std::atomic<int> ok{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < 8; ++t) {
    threads.emplace_back([&] {
      for (int i = 0; i < 50; ++i) {
        if (StatusOf(Get(port(), "/metrics")) == 200) ++ok;
      }
    });
  }
  for (std::thread& thread : threads) thread.join();
  EXPECT_EQ(ok.load(), 400);
}

TEST_F(HttpServerTest, GarbageNeverCrashesTheServer) {
  StartServer();
  std::mt19937 rng(11);
  for (int i = 0; i < 200; ++i) {
    std::string bytes(1 + rng() % 512, '\0');
    for (char& c : bytes) c = static_cast<char>(rng());
    if (i % 3 == 0) bytes += "\r\n\r\n";
    RawClient client(port(), milliseconds(2000));
    client.Send(bytes);
    if (i % 2 == 0) client.ShutdownWrite();
    if (i % 10 == 0) client.ReadAll();  // the others just hang up
  }
  EXPECT_EQ(StatusOf(Get(port(), "/metrics")), 200);
}

TEST_F(HttpServerTest, StopWhileAClientIsConnected) {
  HttpServerOptions options = FastOptions();
  options.read_timeout = milliseconds(20000);  // the client would otherwise be kept 20 s
  StartServer(options);
  const uint16_t bound = port();
  RawClient idle(bound);
  ASSERT_TRUE(idle.connected());
  ASSERT_TRUE(idle.Send("GET /metrics HTTP/1.1\r\n"));  // half a request
  std::this_thread::sleep_for(milliseconds(50));
  const auto start = Clock::now();
  server_->Stop();
  EXPECT_LT(Clock::now() - start, milliseconds(1000));
  EXPECT_EQ(idle.ReadAll(), "");  // closed without a response
  RawClient late(bound);
  EXPECT_FALSE(late.connected());  // no longer listening
}

TEST_F(HttpServerTest, StopIsIdempotentAndFinal) {
  StartServer();
  server_->Stop();
  server_->Stop();
  EXPECT_EQ(server_->Start().code(), StatusCode::kFailedPrecondition);
  server_.reset();  // destructor after Stop

  HttpServer never_started;
  never_started.Stop();
}

TEST_F(HttpServerTest, ConcurrentStopCalls) {
  StartServer();
  std::vector<std::thread> threads;
  for (int i = 0; i < 4; ++i) threads.emplace_back([this] { server_->Stop(); });
  for (std::thread& thread : threads) thread.join();
}

TEST_F(HttpServerTest, RegistrationAndStartErrors) {
  StartServer();
  EXPECT_EQ(server_->Handle("/late", [](const HttpRequest&) { return HttpResponse{}; }).code(),
            StatusCode::kFailedPrecondition);
  EXPECT_EQ(server_->Start().code(), StatusCode::kFailedPrecondition);

  HttpServerOptions same_port = FastOptions();
  same_port.port = port();
  HttpServer clash(same_port);
  EXPECT_EQ(clash.Start().code(), StatusCode::kUnavailable);

  HttpServerOptions foreign = FastOptions();
  foreign.address = "192.0.2.1";  // TEST-NET-1: not an address of this host
  HttpServer unbindable(foreign);
  EXPECT_EQ(unbindable.Start().code(), StatusCode::kUnavailable);

  HttpServer fresh(FastOptions());
  const HttpHandler noop = [](const HttpRequest&) { return HttpResponse{}; };
  EXPECT_EQ(fresh.Handle("metrics", noop).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(fresh.Handle("/x", nullptr).code(), StatusCode::kInvalidArgument);
  EXPECT_TRUE(fresh.Handle("/x", noop).ok());
  EXPECT_EQ(fresh.Handle("/x", noop).code(), StatusCode::kAlreadyExists);
  EXPECT_EQ(MountMetricsAndHealth(&fresh, nullptr).code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace ar3l

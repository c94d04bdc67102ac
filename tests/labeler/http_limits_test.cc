// The cap on a VLM response's decoded size, over real HTTP on loopback: a plain body, a chunked
// one and a gzip bomb (transparent decompression is on) are cut at --max-response-bytes, and the
// backend fails the query on it instead of retrying. The fake VLM cannot send such bodies, so a
// minimal one-shot HTTP server here does. Also: connections kept alive across calls, and a
// folded first header after another response (a libcurl use after free).
#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <array>
#include <atomic>
#include <cctype>
#include <cstdint>
#include <string>
#include <thread>
#include <vector>

#include "services/labeler/core/backends.h"
#include "services/labeler/core/http_client.h"

namespace ar3l::labeler {
namespace {

// Answers every request on 127.0.0.1 with the same raw bytes (status line, headers, body).
class CannedHttpServer {
 public:
  explicit CannedHttpServer(std::string response) : response_(std::move(response)) {
    listen_fd_ = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    address.sin_port = 0;
    socklen_t length = sizeof(address);
    if (listen_fd_ < 0 || bind(listen_fd_, reinterpret_cast<sockaddr*>(&address), length) != 0 ||
        listen(listen_fd_, 8) != 0 ||
        getsockname(listen_fd_, reinterpret_cast<sockaddr*>(&address), &length) != 0) {
      ADD_FAILURE() << "cannot listen on loopback";
      return;
    }
    port_ = ntohs(address.sin_port);
    thread_ = std::thread([this] { Serve(); });
  }

  ~CannedHttpServer() {
    stop_.store(true);
    if (thread_.joinable()) thread_.join();
    if (listen_fd_ >= 0) close(listen_fd_);
  }

  std::string url() const { return "http://127.0.0.1:" + std::to_string(port_); }
  int requests() const { return requests_.load(); }

 private:
  void Serve() {
    while (!stop_.load()) {
      pollfd waiting{listen_fd_, POLLIN, 0};
      if (poll(&waiting, 1, 50) <= 0) continue;
      const int fd = accept(listen_fd_, nullptr, nullptr);
      if (fd < 0) continue;
      ReadRequest(fd);
      requests_.fetch_add(1);
      // The client hangs up once it has had enough: MSG_NOSIGNAL keeps that from being SIGPIPE.
      for (size_t sent = 0; sent < response_.size();) {
        const ssize_t n = send(fd, response_.data() + sent, response_.size() - sent, MSG_NOSIGNAL);
        if (n <= 0) break;
        sent += static_cast<size_t>(n);
      }
      shutdown(fd, SHUT_RDWR);
      close(fd);
    }
  }

  // Reads the headers and a Content-Length body so the client is not reset while sending.
  static void ReadRequest(int fd) {
    std::string request;
    char buffer[65536];
    size_t wanted = std::string::npos;
    while (request.size() < wanted) {
      const ssize_t n = recv(fd, buffer, sizeof(buffer), 0);
      if (n <= 0) return;
      request.append(buffer, static_cast<size_t>(n));
      const size_t end = request.find("\r\n\r\n");
      if (wanted == std::string::npos && end != std::string::npos) {
        std::string headers = request.substr(0, end);
        for (char& c : headers) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
        const size_t at = headers.find("content-length:");
        wanted = end + 4 + (at == std::string::npos ? 0 : std::stoul(headers.substr(at + 15)));
      }
    }
  }

  const std::string response_;
  int listen_fd_ = -1;
  int port_ = 0;
  std::atomic<bool> stop_{false};
  std::atomic<int> requests_{0};
  std::thread thread_;
};

std::string Response(const std::string& headers, const std::string& body) {
  return "HTTP/1.1 200 OK\r\nConnection: close\r\n" + headers + "\r\n" + body;
}

uint32_t Crc32(uint32_t crc, const std::string& bytes, size_t repeat = 1) {
  static const std::array<uint32_t, 256> table = [] {
    std::array<uint32_t, 256> t{};
    for (uint32_t i = 0; i < 256; ++i) {
      uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = c & 1 ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      t[i] = c;
    }
    return t;
  }();
  crc = ~crc;
  for (size_t r = 0; r < repeat; ++r) {
    for (unsigned char b : bytes) crc = table[(crc ^ b) & 0xFF] ^ (crc >> 8);
  }
  return ~crc;
}

// gzip of prefix + `fill` repeated `count` times + suffix, as one fixed-Huffman deflate block
// whose fill is (length 258, distance 1) back-references: ~160x smaller than what it decodes to.
// Hand-made because the tests take no zlib dependency.
std::string Gzip(const std::string& prefix, char fill, size_t count, const std::string& suffix) {
  std::string out = {'\x1f', '\x8b', 8, 0, 0, 0, 0, 0, 0, '\xff'};
  uint32_t bits = 0;
  int used = 0;
  auto put = [&](uint32_t value, int length) {  // LSB first, as deflate packs them
    for (int i = 0; i < length; ++i) {
      bits |= ((value >> i) & 1u) << used;
      if (++used == 8) {
        out += static_cast<char>(bits);
        bits = 0;
        used = 0;
      }
    }
  };
  auto huffman = [&](uint32_t code, int length) {  // Huffman codes go MSB first
    for (int i = length - 1; i >= 0; --i) put((code >> i) & 1u, 1);
  };
  auto literal = [&](unsigned char b) {
    if (b < 144)
      huffman(0x30 + b, 8);
    else
      huffman(0x190 + (b - 144), 9);
  };
  put(1, 1);  // final block
  put(1, 2);  // fixed Huffman codes
  for (unsigned char b : prefix) literal(b);
  size_t left = count;
  if (left > 0) {
    literal(static_cast<unsigned char>(fill));
    --left;
  }
  for (; left >= 258; left -= 258) {
    huffman(0xC5, 8);  // length symbol 285 = 258
    huffman(0, 5);     // distance code 0 = 1
  }
  for (; left > 0; --left) literal(static_cast<unsigned char>(fill));
  for (unsigned char b : suffix) literal(b);
  huffman(0, 7);  // end of block
  if (used > 0) out += static_cast<char>(bits);
  uint32_t crc = Crc32(0, prefix);
  crc = Crc32(crc, std::string(1, fill), count);
  crc = Crc32(crc, suffix);
  const uint32_t size = static_cast<uint32_t>(prefix.size() + count + suffix.size());
  for (uint32_t word : {crc, size}) {
    for (int i = 0; i < 4; ++i) out += static_cast<char>((word >> (8 * i)) & 0xFF);
  }
  return out;
}

std::string GzipResponse(const std::string& compressed) {
  return Response("Content-Type: text/plain\r\nContent-Encoding: gzip\r\nContent-Length: " +
                      std::to_string(compressed.size()) + "\r\n",
                  compressed);
}

HttpClientOptions Options(size_t max_response_bytes) {
  HttpClientOptions options;
  options.total_timeout = std::chrono::milliseconds(20'000);
  options.max_response_bytes = max_response_bytes;
  return options;
}

void ExpectOverTheLimit(const StatusOr<HttpReply>& reply, size_t limit) {
  ASSERT_FALSE(reply.ok()) << "a body over the limit was accepted (" << reply->body.size()
                           << " bytes)";
  EXPECT_EQ(reply.status().code(), StatusCode::kResourceExhausted) << reply.status().ToString();
  EXPECT_NE(reply.status().message().find(std::to_string(limit) + " bytes"), std::string::npos)
      << reply.status().ToString();
  EXPECT_NE(reply.status().message().find("--max-response-bytes"), std::string::npos)
      << reply.status().ToString();
}

TEST(HttpBodyLimitTest, PlainAndChunkedBodiesOverTheLimitFail) {
  const size_t limit = 1 << 20;
  const std::string body(2 << 20, 'x');
  CannedHttpServer sized(Response("Content-Length: " + std::to_string(body.size()) + "\r\n", body));
  HttpClient client(Options(limit));
  ExpectOverTheLimit(client.Post({sized.url() + "/v1/x", {}, "{}"}), limit);

  std::string chunked;
  for (int i = 0; i < 32; ++i) chunked += "10000\r\n" + std::string(0x10000, 'y') + "\r\n";
  chunked += "0\r\n\r\n";
  CannedHttpServer streamed(Response("Transfer-Encoding: chunked\r\n", chunked));
  ExpectOverTheLimit(client.Post({streamed.url() + "/v1/x", {}, "{}"}), limit);
}

TEST(HttpBodyLimitTest, GzipBombIsCutAtTheDefaultLimit) {
  const size_t default_limit = HttpClientOptions().max_response_bytes;
  EXPECT_EQ(default_limit, size_t(16) << 20);
  // 256 MiB once decoded, 1.7 MB on the wire.
  const std::string bomb = Gzip("", '0', size_t(256) << 20, "");
  ASSERT_LT(bomb.size(), size_t(2) << 20);
  CannedHttpServer server(GzipResponse(bomb));
  HttpClient client(Options(default_limit));
  ExpectOverTheLimit(client.Post({server.url() + "/v1/x", {}, "{}"}), default_limit);
}

TEST(HttpBodyLimitTest, BodiesUpToTheLimitAreDecoded) {
  const std::string prefix = "{\"text\":\"", suffix = "\"}";
  const size_t fill = 300'000;
  const size_t size = prefix.size() + fill + suffix.size();
  CannedHttpServer server(GzipResponse(Gzip(prefix, 'a', fill, suffix)));
  HttpClient exact(Options(size));
  StatusOr<HttpReply> reply = exact.Post({server.url() + "/v1/x", {}, "{}"});
  ASSERT_TRUE(reply.ok()) << reply.status().ToString();
  EXPECT_EQ(reply->status, 200);
  EXPECT_EQ(reply->body, prefix + std::string(fill, 'a') + suffix);
  HttpClient one_less(Options(size - 1));
  ExpectOverTheLimit(one_less.Post({server.url() + "/v1/x", {}, "{}"}), size - 1);
}

TEST(HttpBodyLimitTest, BackendFailsTheQueryWithoutRetrying) {
  // An OpenAI answer whose text decodes to 64 MiB.
  CannedHttpServer server(
      GzipResponse(Gzip(R"({"choices":[{"message":{"role":"assistant","content":")", '2',
                        size_t(64) << 20, R"("},"finish_reason":"stop"}]})")));
  BackendConfig config;
  config.kind = "openai";
  config.model = "gpt-4.1-nano";
  config.base_url = server.url();
  config.retry.max_attempts = 4;
  config.retry.initial_backoff = std::chrono::milliseconds(10);
  config.http = Options(size_t(4) << 20);
  auto backend = MakeBackend(config);
  ASSERT_TRUE(backend.ok()) << backend.status().ToString();
  const VlmImage image{"image/png", "PNG"};
  PairTask task;
  task.goal = "balance the pole";
  task.first = &image;
  task.second = &image;
  StatusOr<PairAnswer> answer = (*backend)->Ask(task);
  ASSERT_FALSE(answer.ok());
  EXPECT_EQ(answer.status().code(), StatusCode::kResourceExhausted);
  EXPECT_NE(answer.status().message().find("4194304 bytes"), std::string::npos)
      << answer.status().ToString();
  EXPECT_NE(answer.status().message().find("backend openai"), std::string::npos)
      << answer.status().ToString();
  EXPECT_EQ(server.requests(), 1) << "the same answer would come back: no retry";
  EXPECT_FALSE((*backend)->paused());
}

// Answers any number of requests per connection (HTTP/1.1 keep-alive), one thread per
// connection, and counts the connections.
class KeepAliveServer {
 public:
  KeepAliveServer() {
    listen_fd_ = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t length = sizeof(address);
    if (listen_fd_ < 0 || bind(listen_fd_, reinterpret_cast<sockaddr*>(&address), length) != 0 ||
        listen(listen_fd_, 8) != 0 ||
        getsockname(listen_fd_, reinterpret_cast<sockaddr*>(&address), &length) != 0) {
      ADD_FAILURE() << "cannot listen on loopback";
      return;
    }
    port_ = ntohs(address.sin_port);
    thread_ = std::thread([this] {
      while (!stop_.load()) {
        pollfd waiting{listen_fd_, POLLIN, 0};
        if (poll(&waiting, 1, 50) <= 0) continue;
        const int fd = accept(listen_fd_, nullptr, nullptr);
        if (fd < 0) continue;
        connections_.fetch_add(1);
        workers_.emplace_back([this, fd] { Serve(fd); });
      }
      for (std::thread& worker : workers_) worker.join();
    });
  }

  ~KeepAliveServer() {
    stop_.store(true);
    if (thread_.joinable()) thread_.join();
    if (listen_fd_ >= 0) close(listen_fd_);
  }

  std::string url() const { return "http://127.0.0.1:" + std::to_string(port_); }
  int connections() const { return connections_.load(); }

 private:
  void Serve(int fd) {
    std::string input;
    char buffer[4096];
    while (!stop_.load()) {
      const size_t end = input.find("\r\n\r\n");
      if (end != std::string::npos && input.size() >= end + 6) {  // the requests carry "{}"
        input.erase(0, end + 6);
        const std::string response = "HTTP/1.1 200 OK\r\nContent-Length: 2\r\n\r\n{}";
        if (send(fd, response.data(), response.size(), MSG_NOSIGNAL) <= 0) break;
        continue;
      }
      pollfd readable{fd, POLLIN, 0};
      if (poll(&readable, 1, 50) <= 0) continue;
      const ssize_t n = recv(fd, buffer, sizeof(buffer), 0);
      if (n <= 0) break;
      input.append(buffer, static_cast<size_t>(n));
    }
    close(fd);
  }

  int listen_fd_ = -1;
  int port_ = 0;
  std::atomic<bool> stop_{false};
  std::atomic<int> connections_{0};
  std::vector<std::thread> workers_;
  std::thread thread_;
};

HttpPost PostTo(const std::string& url) {
  HttpPost post;
  post.url = url + "/v1/chat/completions";
  post.body = "{}";
  return post;
}

TEST(HttpClientTest, ConnectionsAreKeptAliveAcrossCalls) {
  KeepAliveServer server;
  HttpClient client(Options(1 << 20));
  for (int i = 0; i < 4; ++i) {
    StatusOr<HttpReply> reply = client.Post(PostTo(server.url()));
    ASSERT_TRUE(reply.ok()) << reply.status().ToString();
    EXPECT_EQ(reply->status, 200);
    EXPECT_EQ(reply->body, "{}");
  }
  EXPECT_EQ(server.connections(), 1);
}

// libcurl 7.88 (Debian 12) kept a pointer to the last header of an easy handle's previous
// response; a response whose first header line is folded then unfolded into freed memory
// (curl#11101; found by tests/fuzz http_client_reply). Each call has a fresh easy handle now,
// and curl refuses a folded line with nothing before it.
TEST(HttpClientTest, FoldedFirstHeaderAfterAnotherResponseIsRefused) {
  CannedHttpServer ok(Response("Content-Length: 2\r\nX-Last: header\r\n", "{}"));
  CannedHttpServer folded("HTTP/1.1 200 OK\r\n x: y\r\nContent-Length: 2\r\n\r\n{}");
  HttpClient client(Options(1 << 20));
  for (int i = 0; i < 3; ++i) {
    StatusOr<HttpReply> reply = client.Post(PostTo(ok.url()));
    ASSERT_TRUE(reply.ok()) << reply.status().ToString();
    EXPECT_EQ(reply->body, "{}");
    reply = client.Post(PostTo(folded.url()));
    ASSERT_FALSE(reply.ok());
    EXPECT_EQ(reply.status().code(), StatusCode::kUnavailable) << reply.status().ToString();
  }
}

}  // namespace
}  // namespace ar3l::labeler

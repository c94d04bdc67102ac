// What a VLM API server can send back to the labeler (services/labeler/core/http_client.cc): the
// input is written, as the raw HTTP response, by a server on a loopback port to
// HttpClient::Post. Covers our header callback, the --max-response-bytes cap on the decoded
// body (gzip bombs and chunked bodies included: a longer body must end RESOURCE_EXHAUSTED,
// never arrive) and then the three wire formats' ParseReply on whatever did arrive.
//
// Input: the response bytes after fuzz::Expand (0xFE hi lo unit 0xFF repeats unit), e.g.
// "HTTP/1.1 200 OK\r\nContent-Length: 2\r\n\r\n{}". A first byte 0xFD first has the same
// client fetch a plain response with headers (the client pools its connection caches, so
// what one response leaves behind meets the next; libcurl 7.88 left a dangling header pointer
// in a reused easy handle, see http_client.cc).
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <cctype>
#include <condition_variable>
#include <mutex>
#include <thread>

#include "services/labeler/core/http_client.h"
#include "services/labeler/core/vlm_wire.h"
#include "tests/fuzz/fuzz_support.h"

using namespace ar3l;
using namespace ar3l::labeler;

namespace {

constexpr size_t kMaxResponseBytes = 4096;

// Answers every connection with the current response: reads the request (head and
// Content-Length body, so that closing does not reset the connection), writes, closes.
class CannedServer {
 public:
  CannedServer() {
    listen_fd_ = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    FUZZ_CHECK(listen_fd_ >= 0);
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    FUZZ_CHECK(::bind(listen_fd_, reinterpret_cast<sockaddr*>(&address), sizeof(address)) == 0);
    FUZZ_CHECK(::listen(listen_fd_, 16) == 0);
    socklen_t length = sizeof(address);
    FUZZ_CHECK(::getsockname(listen_fd_, reinterpret_cast<sockaddr*>(&address), &length) == 0);
    port_ = ntohs(address.sin_port);
    std::thread([this] { Serve(); }).detach();
  }

  uint16_t port() const { return port_; }

  void SetResponse(std::string response) {
    std::lock_guard<std::mutex> lock(mutex_);
    response_ = std::move(response);
  }

 private:
  void Serve() {
    for (;;) {
      const int fd = ::accept4(listen_fd_, nullptr, nullptr, SOCK_CLOEXEC);
      if (fd < 0) continue;
      timeval timeout{5, 0};
      ::setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof(timeout));
      ::setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &timeout, sizeof(timeout));
      ReadRequest(fd);
      std::string response;
      {
        std::lock_guard<std::mutex> lock(mutex_);
        response = response_;
      }
      size_t sent = 0;
      while (sent < response.size()) {
        const ssize_t n = ::send(fd, response.data() + sent, response.size() - sent, MSG_NOSIGNAL);
        if (n <= 0) break;  // the client gave up (over the limit)
        sent += static_cast<size_t>(n);
      }
      ::shutdown(fd, SHUT_WR);
      char drain[1024];
      while (::recv(fd, drain, sizeof(drain), 0) > 0) {
      }
      ::close(fd);
    }
  }

  static void ReadRequest(int fd) {
    std::string request;
    char chunk[4096];
    size_t head_end = std::string::npos;
    while (head_end == std::string::npos) {
      const ssize_t n = ::recv(fd, chunk, sizeof(chunk), 0);
      if (n <= 0) return;
      request.append(chunk, static_cast<size_t>(n));
      head_end = request.find("\r\n\r\n");
    }
    size_t body = 0;
    std::string lower = request.substr(0, head_end);
    for (char& c : lower) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    const size_t at = lower.find("\r\ncontent-length:");
    if (at != std::string::npos) body = std::strtoul(lower.c_str() + at + 17, nullptr, 10);
    while (request.size() < head_end + 4 + body) {
      const ssize_t n = ::recv(fd, chunk, sizeof(chunk), 0);
      if (n <= 0) return;
      request.append(chunk, static_cast<size_t>(n));
    }
  }

  int listen_fd_ = -1;
  uint16_t port_ = 0;
  std::mutex mutex_;
  std::string response_;
};

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static CannedServer* server = new CannedServer;  // lives as long as the process
  static HttpClient* client = [] {
    HttpClientOptions options;
    options.connect_timeout = std::chrono::milliseconds(2000);
    options.total_timeout = std::chrono::milliseconds(5000);
    options.max_response_bytes = kMaxResponseBytes;
    return new HttpClient(options);
  }();
  static const auto gemini = MakeWireFormat("gemini");
  static const auto openai = MakeWireFormat("openai");
  static const auto anthropic = MakeWireFormat("anthropic");

  HttpPost post;
  post.url = "http://127.0.0.1:" + std::to_string(server->port()) + "/v1/chat/completions";
  post.headers = {{"Content-Type", "application/json"}};
  post.body = "{}";
  if (size > 0 && data[0] == 0xFD) {
    server->SetResponse("HTTP/1.1 200 OK\r\nContent-Length: 2\r\nX-Before: 1\r\n\r\n{}");
    // The previous input's reply may have left bytes after a complete response on the
    // connection libcurl kept alive (a second response, garbage): reusing it costs one
    // UNAVAILABLE ("Received HTTP/0.9"), libcurl drops it, and the next call must work.
    StatusOr<HttpReply> canned = client->Post(post);
    if (!canned.ok()) {
      FUZZ_CHECK(canned.status().code() == StatusCode::kUnavailable);
      canned = client->Post(post);
    }
    FUZZ_CHECK(canned.ok());
    ++data, --size;
  }
  server->SetResponse(fuzz::Expand(fuzz::AsText(data, size), size_t(1) << 20));
  const StatusOr<HttpReply> reply = client->Post(post);
  if (!reply.ok()) {
    const StatusCode code = reply.status().code();
    FUZZ_CHECK(code == StatusCode::kUnavailable || code == StatusCode::kResourceExhausted ||
               code == StatusCode::kDeadlineExceeded);
    return 0;
  }
  // The cap holds on what arrived, whatever the encoding.
  FUZZ_CHECK(reply->body.size() <= kMaxResponseBytes);
  for (const auto& [name, value] : reply->headers) {
    for (char c : name) FUZZ_CHECK(!std::isupper(static_cast<unsigned char>(c)));
  }
  for (const auto* format : {gemini->get(), openai->get(), anthropic->get()}) {
    const ChatReply chat = format->ParseReply(*reply);
    if (chat.retry_after) {
      FUZZ_CHECK(chat.retry_after->count() >= 0 && *chat.retry_after <= wire::kLongestRetryHint);
    }
  }
  return 0;
}

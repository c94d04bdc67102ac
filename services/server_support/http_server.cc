#include "services/server_support/http_server.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <exception>
#include <map>
#include <thread>

#include "common/metrics.h"
#include "common/mutex.h"
#include "common/thread_annotations.h"

namespace ar3l {
namespace {

using Clock = std::chrono::steady_clock;

// How long we keep reading (and discarding) after the response, so that unread request bytes
// do not make the kernel reset the connection before the client has read the response.
constexpr std::chrono::milliseconds kMaxLinger{1000};
constexpr size_t kMaxLingerBytes = 1 << 20;
constexpr std::chrono::milliseconds kAcceptPause{100};  // after EMFILE and the like
// Accepts per poll round, as a fraction of max_connections: a connection accepted in one round
// is read in the next before more accepts can evict it, so a burst of new connections cannot
// push out a client whose request is already on its way.
constexpr size_t kAcceptBatchDivisor = 2;
constexpr size_t kReadChunk = 4096;
constexpr size_t kNone = static_cast<size_t>(-1);

// Owns a file descriptor; closes it on destruction.
class UniqueFd {
 public:
  UniqueFd() = default;
  explicit UniqueFd(int fd) : fd_(fd) {}
  ~UniqueFd() { Reset(); }
  UniqueFd(UniqueFd&& other) noexcept : fd_(other.Release()) {}
  UniqueFd& operator=(UniqueFd&& other) noexcept {
    if (this != &other) {
      Reset();
      fd_ = other.Release();
    }
    return *this;
  }
  UniqueFd(const UniqueFd&) = delete;
  UniqueFd& operator=(const UniqueFd&) = delete;

  int get() const { return fd_; }
  bool valid() const { return fd_ >= 0; }
  int Release() { return std::exchange(fd_, -1); }
  void Reset() {
    if (fd_ >= 0) ::close(fd_);
    fd_ = -1;
  }

 private:
  int fd_ = -1;
};

std::string ErrnoText(const char* what) { return std::string(what) + ": " + std::strerror(errno); }

// ---- parsing ---------------------------------------------------------------------------------

bool IsTchar(unsigned char c) {
  if (c >= '0' && c <= '9') return true;
  if ((c | 0x20) >= 'a' && (c | 0x20) <= 'z') return true;
  return std::strchr("!#$%&'*+-.^_`|~", c) != nullptr && c != '\0';
}

bool IsToken(std::string_view s) {
  return !s.empty() && std::all_of(s.begin(), s.end(), [](char c) { return IsTchar(c); });
}

bool IsFieldValueChar(unsigned char c) { return c == '\t' || (c >= 0x20 && c != 0x7F); }

bool IsTargetChar(unsigned char c) { return c > 0x20 && c < 0x7F; }

std::string ToLower(std::string_view s) {
  std::string out(s);
  for (char& c : out) {
    if (c >= 'A' && c <= 'Z') c = static_cast<char>(c - 'A' + 'a');
  }
  return out;
}

std::string_view TrimBlanks(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t')) s.remove_suffix(1);
  return s;
}

// Lines of `head` without their "\n" or "\r\n".
std::vector<std::string_view> SplitLines(std::string_view head) {
  std::vector<std::string_view> lines;
  while (!head.empty()) {
    const size_t end = head.find('\n');
    std::string_view line = head.substr(0, end);
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    lines.push_back(line);
    if (end == std::string_view::npos) break;
    head.remove_prefix(end + 1);
  }
  return lines;
}

Status ParseVersion(std::string_view version, HttpRequest* request) {
  const bool shaped = version.size() == 8 && version.substr(0, 5) == "HTTP/" && version[5] >= '0' &&
                      version[5] <= '9' && version[6] == '.' && version[7] >= '0' &&
                      version[7] <= '9';
  if (!shaped) return InvalidArgumentError("malformed HTTP version");
  if (version[5] != '1' || (version[7] != '0' && version[7] != '1')) {
    return Status(StatusCode::kUnimplemented, "HTTP version not supported");
  }
  request->version_minor = version[7] - '0';
  return Status::Ok();
}

Status ParseTarget(std::string_view target, HttpRequest* request) {
  if (target.empty() ||
      !std::all_of(target.begin(), target.end(), [](char c) { return IsTargetChar(c); })) {
    return InvalidArgumentError("malformed request target");
  }
  request->target = std::string(target);
  std::string_view path = target;
  const std::string lower = ToLower(target.substr(0, 8));
  if (lower.rfind("http://", 0) == 0 || lower.rfind("https://", 0) == 0) {
    path.remove_prefix(path.find("//") + 2);  // absolute-form: drop scheme and authority
    const size_t slash = path.find_first_of("/?");
    path = slash == std::string_view::npos ? std::string_view("/") : path.substr(slash);
    if (path.front() == '?') return InvalidArgumentError("malformed request target");
  } else if (path != "*" && path.front() != '/') {
    return InvalidArgumentError("malformed request target");
  }
  const size_t question = path.find('?');
  request->path = std::string(path.substr(0, question));
  if (question != std::string_view::npos) request->query = std::string(path.substr(question + 1));
  return Status::Ok();
}

Status ParseRequestLine(std::string_view line, HttpRequest* request) {
  const size_t first = line.find(' ');
  const size_t second = first == std::string_view::npos ? first : line.find(' ', first + 1);
  if (second == std::string_view::npos || line.find(' ', second + 1) != std::string_view::npos) {
    return InvalidArgumentError("malformed request line");
  }
  const std::string_view method = line.substr(0, first);
  if (!IsToken(method)) return InvalidArgumentError("malformed method");
  request->method = std::string(method);
  AR3L_RETURN_IF_ERROR(ParseTarget(line.substr(first + 1, second - first - 1), request));
  return ParseVersion(line.substr(second + 1), request);
}

Status ParseHeaderLine(std::string_view line, HttpRequest* request) {
  if (line.front() == ' ' || line.front() == '\t') {
    return InvalidArgumentError("obsolete header line folding");
  }
  const size_t colon = line.find(':');
  if (colon == std::string_view::npos || !IsToken(line.substr(0, colon))) {
    return InvalidArgumentError("malformed header line");
  }
  const std::string_view value = TrimBlanks(line.substr(colon + 1));
  if (!std::all_of(value.begin(), value.end(), [](char c) { return IsFieldValueChar(c); })) {
    return InvalidArgumentError("control character in a header value");
  }
  request->headers.emplace_back(ToLower(line.substr(0, colon)), std::string(value));
  return Status::Ok();
}

Status CheckHost(const HttpRequest& request) {
  const auto hosts = std::count_if(request.headers.begin(), request.headers.end(),
                                   [](const auto& header) { return header.first == "host"; });
  if (hosts > 1) return InvalidArgumentError("more than one Host header");
  if (hosts == 0 && request.version_minor == 1) {
    return InvalidArgumentError("HTTP/1.1 request without a Host header");
  }
  return Status::Ok();
}

// Where the head ends: {length of the head without the blank line, length including it}, or
// npos in `.first` when the blank line has not arrived. Scans from `from`.
std::pair<size_t, size_t> FindHeadEnd(const std::string& buffer, size_t from) {
  for (size_t i = buffer.find('\n', from); i != std::string::npos; i = buffer.find('\n', i + 1)) {
    if (i + 1 < buffer.size() && buffer[i + 1] == '\n') return {i, i + 2};
    if (i + 2 < buffer.size() && buffer[i + 1] == '\r' && buffer[i + 2] == '\n') {
      return {i, i + 3};
    }
  }
  return {std::string::npos, 0};
}

// ---- responses -------------------------------------------------------------------------------

bool IsValidContentType(const std::string& s) {
  return std::all_of(s.begin(), s.end(),
                     [](char c) { return IsFieldValueChar(static_cast<unsigned char>(c)); });
}

std::string SerializeResponse(const HttpResponse& response, bool head_only, bool allow_header) {
  std::string out = "HTTP/1.1 " + HttpStatusLine(response.status) + "\r\n";
  out += "Content-Type: " + response.content_type + "\r\n";
  out += "Content-Length: " + std::to_string(response.body.size()) + "\r\n";
  out += "Connection: close\r\n";
  if (allow_header) out += "Allow: GET, HEAD\r\n";
  out += "\r\n";
  if (!head_only) out += response.body;
  return out;
}

std::string ErrorResponse(int status, bool head_only = false, bool allow_header = false) {
  HttpResponse response;
  response.status = status;
  response.body = HttpStatusLine(status) + "\n";
  return SerializeResponse(response, head_only, allow_header);
}

int StatusForParseError(const Status& status) {
  return status.code() == StatusCode::kUnimplemented ? 505 : 400;
}

HttpResponse CallHandler(const HttpHandler& handler, const HttpRequest& request) {
  HttpResponse response;
  try {
    response = handler(request);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "http: handler of %s threw: %s\n", request.path.c_str(), e.what());
    return HttpResponse{500, "text/plain; charset=utf-8", "500 Internal Server Error\n"};
  } catch (...) {
    std::fprintf(stderr, "http: handler of %s threw\n", request.path.c_str());
    return HttpResponse{500, "text/plain; charset=utf-8", "500 Internal Server Error\n"};
  }
  if (response.status < 200 || response.status > 599 ||
      !IsValidContentType(response.content_type)) {
    std::fprintf(stderr, "http: handler of %s returned an invalid response\n",
                 request.path.c_str());
    return HttpResponse{500, "text/plain; charset=utf-8", "500 Internal Server Error\n"};
  }
  return response;
}

// ---- sockets ---------------------------------------------------------------------------------

uint16_t BoundPort(int fd) {
  sockaddr_storage address{};
  socklen_t length = sizeof(address);
  if (::getsockname(fd, reinterpret_cast<sockaddr*>(&address), &length) != 0) return 0;
  if (address.ss_family == AF_INET) {
    return ntohs(reinterpret_cast<const sockaddr_in*>(&address)->sin_port);
  }
  if (address.ss_family == AF_INET6) {
    return ntohs(reinterpret_cast<const sockaddr_in6*>(&address)->sin6_port);
  }
  return 0;
}

StatusOr<UniqueFd> ListenOn(const addrinfo& info, int backlog) {
  UniqueFd fd(
      ::socket(info.ai_family, info.ai_socktype | SOCK_NONBLOCK | SOCK_CLOEXEC, info.ai_protocol));
  if (!fd.valid()) return UnavailableError(ErrnoText("socket"));
  const int one = 1;
  ::setsockopt(fd.get(), SOL_SOCKET, SO_REUSEADDR, &one, sizeof(one));
  if (::bind(fd.get(), info.ai_addr, info.ai_addrlen) != 0) {
    return UnavailableError(ErrnoText("bind"));
  }
  if (::listen(fd.get(), backlog) != 0) return UnavailableError(ErrnoText("listen"));
  return fd;
}

StatusOr<UniqueFd> Listen(const std::string& address, uint16_t port, int backlog) {
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  hints.ai_flags = AI_PASSIVE | AI_NUMERICSERV;
  addrinfo* results = nullptr;
  const std::string service = std::to_string(port);
  const int rc =
      ::getaddrinfo(address.empty() ? nullptr : address.c_str(), service.c_str(), &hints, &results);
  if (rc != 0) {
    return UnavailableError("http: cannot resolve " + address + ": " + ::gai_strerror(rc));
  }
  std::unique_ptr<addrinfo, decltype(&::freeaddrinfo)> owner(results, &::freeaddrinfo);
  Status last = UnavailableError("http: no address for " + address);
  for (const addrinfo* info = results; info != nullptr; info = info->ai_next) {
    StatusOr<UniqueFd> fd = ListenOn(*info, backlog);
    if (fd.ok()) return fd;
    last = fd.status();
  }
  return Status(last.code(),
                "http: cannot listen on " + address + ":" + service + ": " + last.message());
}

struct Connection {
  enum class State { kReading, kWriting, kLingering };

  UniqueFd fd;
  State state = State::kReading;
  Clock::time_point deadline;
  std::string input;
  size_t scanned = 0;  // input before this has no head end
  std::string output;
  size_t written = 0;
  size_t discarded = 0;
  bool close_after_write = false;  // no lingering: the peer is gone or timed out
};

}  // namespace

// ---- the server ------------------------------------------------------------------------------

class HttpServer::Impl {
 public:
  explicit Impl(HttpServerOptions options) : options_(std::move(options)) {
    options_.max_connections = std::max<size_t>(options_.max_connections, 1);
  }

  Status Handle(const std::string& path, HttpHandler handler);
  Status Start();
  void Stop();
  uint16_t port() const { return port_.load(); }

 private:
  // Where BuildPollSet() put what in the pollfd array.
  struct PollSet {
    bool listening = false;  // fds[1] is the listening socket
    size_t first_connection = 0;
    size_t connections = 0;  // connections_[i] is at fds[first_connection + i]
  };

  void Run();
  PollSet BuildPollSet(std::vector<pollfd>* fds) const;
  int PollTimeoutMs(Clock::time_point now) const;
  void AcceptConnections();
  // The index in connections_ of the connection a new one replaces when every slot is taken:
  // the oldest lingering after its response (done with, its FIN sent), else the oldest still
  // reading its request head; never one writing a response. kNone if none.
  size_t Evictable() const;
  void Evict(Connection* connection);  // 503 (if still reading, best effort) and close
  void EraseClosed();
  void Service(Connection* connection, short revents);
  void OnReadable(Connection* connection);
  void OnRequestComplete(Connection* connection, std::string_view head);
  bool RejectEarly(Connection* connection);
  void OnWritable(Connection* connection);
  void OnLingering(Connection* connection);
  void Respond(Connection* connection, std::string response);
  void ExpireDeadlines(Clock::time_point now);
  void BeginStopping();
  std::string Dispatch(const HttpRequest& request) const;

  HttpServerOptions options_;
  std::map<std::string, HttpHandler> handlers_;  // immutable once started
  std::atomic<uint16_t> port_{0};

  Mutex mutex_;  // guards the lifecycle below
  bool started_ AR3L_GUARDED_BY(mutex_) = false;
  bool stop_signalled_ AR3L_GUARDED_BY(mutex_) = false;
  std::thread thread_ AR3L_GUARDED_BY(mutex_);
  UniqueFd wake_write_ AR3L_GUARDED_BY(mutex_);
  // Set by Start() before the serving thread starts, then read by that thread only.
  UniqueFd wake_read_;

  // Serving thread only.
  UniqueFd listen_fd_;
  std::vector<Connection> connections_;
  bool stopping_ = false;
  Clock::time_point accept_paused_until_;
};

Status HttpServer::Impl::Handle(const std::string& path, HttpHandler handler) {
  MutexLock lock(&mutex_);
  if (started_) return FailedPreconditionError("http: handlers must be added before Start()");
  if (path.empty() || path.front() != '/') {
    return InvalidArgumentError("http: path must start with '/': " + path);
  }
  if (!handler) return InvalidArgumentError("http: empty handler for " + path);
  if (!handlers_.emplace(path, std::move(handler)).second) {
    return AlreadyExistsError("http: a handler for " + path + " exists");
  }
  return Status::Ok();
}

Status HttpServer::Impl::Start() {
  MutexLock lock(&mutex_);
  if (started_) return FailedPreconditionError("http: server already started");
  StatusOr<UniqueFd> listen_fd = Listen(options_.address, options_.port, options_.listen_backlog);
  if (!listen_fd.ok()) return listen_fd.status();
  int pipe_fds[2];
  if (::pipe2(pipe_fds, O_NONBLOCK | O_CLOEXEC) != 0) return InternalError(ErrnoText("pipe2"));
  wake_read_ = UniqueFd(pipe_fds[0]);
  wake_write_ = UniqueFd(pipe_fds[1]);
  listen_fd_ = std::move(*listen_fd);
  port_.store(BoundPort(listen_fd_.get()));
  started_ = true;
  thread_ = std::thread([this] { Run(); });
  return Status::Ok();
}

void HttpServer::Impl::Stop() {
  MutexLock lock(&mutex_);
  started_ = true;  // a stopped server never starts
  if (!thread_.joinable()) return;
  if (!stop_signalled_) {
    const char byte = 1;
    while (::write(wake_write_.get(), &byte, 1) < 0 && errno == EINTR) {
    }
    stop_signalled_ = true;
  }
  if (thread_.get_id() != std::this_thread::get_id()) thread_.join();  // not from a handler
}

void HttpServer::Impl::Run() {
  std::vector<pollfd> fds;
  while (!stopping_ || !connections_.empty()) {
    const PollSet set = BuildPollSet(&fds);
    const int ready = ::poll(fds.data(), fds.size(), PollTimeoutMs(Clock::now()));
    if (ready < 0 && errno != EINTR) {
      std::fprintf(stderr, "http: %s\n", ErrnoText("poll").c_str());
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
      continue;
    }
    if (ready > 0) {
      if (!stopping_ && fds[0].revents != 0) BeginStopping();
      // Requests that arrived are served before accepting, which may evict (see Evictable).
      for (size_t i = 0; i < set.connections; ++i) {
        const short revents = fds[set.first_connection + i].revents;
        if (revents != 0 && connections_[i].fd.valid()) Service(&connections_[i], revents);
      }
      EraseClosed();
      if (!stopping_ && set.listening && fds[1].revents != 0) AcceptConnections();
    }
    ExpireDeadlines(Clock::now());
    EraseClosed();
  }
  listen_fd_.Reset();
}

HttpServer::Impl::PollSet HttpServer::Impl::BuildPollSet(std::vector<pollfd>* fds) const {
  fds->clear();
  // The wake pipe stays readable once signalled: poll it only until we act on it.
  fds->push_back({stopping_ ? -1 : wake_read_.get(), POLLIN, 0});
  PollSet set;
  set.listening = !stopping_ && Clock::now() >= accept_paused_until_ &&
                  (connections_.size() < options_.max_connections || Evictable() != kNone);
  if (set.listening) fds->push_back({listen_fd_.get(), POLLIN, 0});
  set.first_connection = fds->size();
  set.connections = connections_.size();
  for (const Connection& connection : connections_) {
    const short events = connection.state == Connection::State::kWriting ? POLLOUT : POLLIN;
    fds->push_back({connection.fd.get(), events, 0});
  }
  return set;
}

int HttpServer::Impl::PollTimeoutMs(Clock::time_point now) const {
  Clock::time_point next = Clock::time_point::max();
  for (const Connection& connection : connections_) next = std::min(next, connection.deadline);
  if (!stopping_ && accept_paused_until_ > now) next = std::min(next, accept_paused_until_);
  if (next == Clock::time_point::max()) return -1;
  if (next <= now) return 0;
  const auto ms = std::chrono::ceil<std::chrono::milliseconds>(next - now).count();
  return static_cast<int>(std::min<int64_t>(ms, int64_t{60000}));
}

void HttpServer::Impl::EraseClosed() {
  connections_.erase(std::remove_if(connections_.begin(), connections_.end(),
                                    [](const Connection& c) { return !c.fd.valid(); }),
                     connections_.end());
}

// connections_ is in accept order, so the first match is the oldest.
size_t HttpServer::Impl::Evictable() const {
  for (const auto state : {Connection::State::kLingering, Connection::State::kReading}) {
    for (size_t i = 0; i < connections_.size(); ++i) {
      if (connections_[i].fd.valid() && connections_[i].state == state) return i;
    }
  }
  return kNone;
}

void HttpServer::Impl::AcceptConnections() {
  const size_t batch = std::max<size_t>(1, options_.max_connections / kAcceptBatchDivisor);
  for (size_t accepted = 0; accepted < batch;) {
    size_t victim = kNone;
    if (connections_.size() >= options_.max_connections) {
      victim = Evictable();
      if (victim == kNone) return;  // every slot is writing a response: wait in the backlog
    }
    UniqueFd fd(::accept4(listen_fd_.get(), nullptr, nullptr, SOCK_NONBLOCK | SOCK_CLOEXEC));
    if (!fd.valid()) {
      if (errno == EINTR || errno == ECONNABORTED) continue;
      if (errno != EAGAIN && errno != EWOULDBLOCK) {
        std::fprintf(stderr, "http: %s\n", ErrnoText("accept").c_str());
        accept_paused_until_ = Clock::now() + kAcceptPause;  // e.g. out of descriptors
      }
      return;
    }
    ++accepted;
    if (victim != kNone) {
      Evict(&connections_[victim]);
      EraseClosed();
    }
    Connection connection;
    connection.fd = std::move(fd);
    connection.deadline = Clock::now() + options_.read_timeout;
    connections_.push_back(std::move(connection));
  }
}

void HttpServer::Impl::Evict(Connection* connection) {
  if (connection->state == Connection::State::kReading) {
    // Best effort and never blocking: the slot is freed now, whatever the peer does.
    const std::string response = ErrorResponse(503);
    (void)::send(connection->fd.get(), response.data(), response.size(),
                 MSG_NOSIGNAL | MSG_DONTWAIT);
  }
  connection->fd.Reset();
}

void HttpServer::Impl::Service(Connection* connection, short revents) {
  if ((revents & POLLNVAL) != 0) {
    connection->fd.Reset();
    return;
  }
  switch (connection->state) {
    case Connection::State::kReading: OnReadable(connection); break;
    case Connection::State::kWriting: OnWritable(connection); break;
    case Connection::State::kLingering: OnLingering(connection); break;
  }
}

void HttpServer::Impl::OnReadable(Connection* connection) {
  char chunk[kReadChunk];
  const ssize_t n = ::recv(connection->fd.get(), chunk, sizeof(chunk), 0);
  if (n < 0) {
    if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR) connection->fd.Reset();
    return;
  }
  if (n == 0) {  // the client closed its side before the end of the headers
    connection->close_after_write = true;
    if (connection->input.empty()) {
      connection->fd.Reset();
    } else {
      Respond(connection, ErrorResponse(400));
    }
    return;
  }
  connection->input.append(chunk, static_cast<size_t>(n));
  const auto [head_length, total_length] = FindHeadEnd(connection->input, connection->scanned);
  connection->scanned = connection->input.size() < 2 ? 0 : connection->input.size() - 2;
  const bool complete = head_length != std::string::npos;
  if ((complete ? total_length : connection->input.size()) > options_.max_header_bytes) {
    Respond(connection, ErrorResponse(431));
  } else if (complete) {
    OnRequestComplete(connection, std::string_view(connection->input).substr(0, head_length));
  } else {
    RejectEarly(connection);
  }
}

// A request line that is complete and already malformed gets its 400 without waiting for
// the rest of the head.
bool HttpServer::Impl::RejectEarly(Connection* connection) {
  std::string_view input = connection->input;
  while (!input.empty() && (input.front() == '\r' || input.front() == '\n')) {
    input.remove_prefix(1);
  }
  const size_t end = input.find('\n');
  if (end == std::string_view::npos) return false;
  std::string_view line = input.substr(0, end);
  if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
  HttpRequest ignored;
  const Status status = ParseRequestLine(line, &ignored);
  if (status.ok()) return false;
  Respond(connection, ErrorResponse(StatusForParseError(status)));
  return true;
}

void HttpServer::Impl::OnRequestComplete(Connection* connection, std::string_view head) {
  StatusOr<HttpRequest> request = ParseHttpRequestHead(head);
  if (!request.ok()) {
    Respond(connection, ErrorResponse(StatusForParseError(request.status())));
    return;
  }
  Respond(connection, Dispatch(*request));
}

std::string HttpServer::Impl::Dispatch(const HttpRequest& request) const {
  const auto it = handlers_.find(request.path);
  const bool head = request.method == "HEAD";
  if (it == handlers_.end()) return ErrorResponse(404, head);
  if (request.method != "GET" && !head) {
    return ErrorResponse(405, /*head_only=*/false, /*allow_header=*/true);
  }
  return SerializeResponse(CallHandler(it->second, request), head, false);
}

void HttpServer::Impl::Respond(Connection* connection, std::string response) {
  connection->output = std::move(response);
  connection->written = 0;
  connection->state = Connection::State::kWriting;
  connection->deadline = Clock::now() + options_.write_timeout;
  OnWritable(connection);  // most responses fit in the socket buffer right away
}

void HttpServer::Impl::OnWritable(Connection* connection) {
  while (connection->written < connection->output.size()) {
    const ssize_t n = ::send(connection->fd.get(), connection->output.data() + connection->written,
                             connection->output.size() - connection->written, MSG_NOSIGNAL);
    if (n < 0) {
      if (errno == EINTR) continue;
      if (errno != EAGAIN && errno != EWOULDBLOCK) connection->fd.Reset();
      return;
    }
    connection->written += static_cast<size_t>(n);
  }
  if (connection->close_after_write || stopping_) {
    connection->fd.Reset();
    return;
  }
  ::shutdown(connection->fd.get(), SHUT_WR);
  connection->state = Connection::State::kLingering;
  connection->deadline = Clock::now() + std::min(kMaxLinger, options_.read_timeout);
}

void HttpServer::Impl::OnLingering(Connection* connection) {
  char chunk[kReadChunk];
  const ssize_t n = ::recv(connection->fd.get(), chunk, sizeof(chunk), 0);
  if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR)) return;
  if (n > 0) connection->discarded += static_cast<size_t>(n);
  if (n <= 0 || connection->discarded > kMaxLingerBytes) connection->fd.Reset();
}

void HttpServer::Impl::ExpireDeadlines(Clock::time_point now) {
  for (Connection& connection : connections_) {
    if (!connection.fd.valid() || now < connection.deadline) continue;
    if (connection.state == Connection::State::kReading) {
      connection.close_after_write = true;       // a slow client does not get to hold its slot
      Respond(&connection, ErrorResponse(408));  // best effort
    } else {
      connection.fd.Reset();
    }
  }
}

void HttpServer::Impl::BeginStopping() {
  stopping_ = true;
  listen_fd_.Reset();  // new connections are refused from now on
  for (Connection& connection : connections_) {
    if (connection.state != Connection::State::kWriting) connection.fd.Reset();
  }
}

// ---- public surface --------------------------------------------------------------------------

const std::string* HttpRequest::Header(std::string_view lower_case_name) const {
  for (const auto& header : headers) {
    if (header.first == lower_case_name) return &header.second;
  }
  return nullptr;
}

HttpServer::HttpServer(HttpServerOptions options)
    : impl_(std::make_unique<Impl>(std::move(options))) {}

HttpServer::~HttpServer() { Stop(); }

Status HttpServer::Handle(const std::string& path, HttpHandler handler) {
  return impl_->Handle(path, std::move(handler));
}

Status HttpServer::Start() { return impl_->Start(); }

void HttpServer::Stop() { impl_->Stop(); }

uint16_t HttpServer::port() const { return impl_->port(); }

Status MountMetricsAndHealth(HttpServer* server, const MetricsRegistry* registry,
                             std::function<bool()> healthy) {
  if (server == nullptr || registry == nullptr) {
    return InvalidArgumentError("http: MountMetricsAndHealth needs a server and a registry");
  }
  AR3L_RETURN_IF_ERROR(server->Handle("/metrics", [registry](const HttpRequest&) {
    return HttpResponse{200, kPrometheusTextContentType, registry->RenderText()};
  }));
  return server->Handle("/healthz", [healthy = std::move(healthy)](const HttpRequest&) {
    const bool ok = !healthy || healthy();
    return HttpResponse{ok ? 200 : 503, "text/plain; charset=utf-8", ok ? "ok\n" : "unhealthy\n"};
  });
}

StatusOr<HttpRequest> ParseHttpRequestHead(std::string_view head) {
  std::vector<std::string_view> lines = SplitLines(head);
  auto line = lines.begin();
  while (line != lines.end() && line->empty()) ++line;  // RFC 9112 2.2: leading empty lines
  if (line == lines.end()) return InvalidArgumentError("empty request");
  HttpRequest request;
  AR3L_RETURN_IF_ERROR(ParseRequestLine(*line, &request));
  for (++line; line != lines.end(); ++line) {
    if (line->empty()) return InvalidArgumentError("empty header line");
    AR3L_RETURN_IF_ERROR(ParseHeaderLine(*line, &request));
  }
  AR3L_RETURN_IF_ERROR(CheckHost(request));
  return request;
}

std::string HttpStatusLine(int status) {
  static const std::map<int, const char*> kReasons = {
      {200, "OK"},
      {204, "No Content"},
      {400, "Bad Request"},
      {401, "Unauthorized"},
      {403, "Forbidden"},
      {404, "Not Found"},
      {405, "Method Not Allowed"},
      {408, "Request Timeout"},
      {413, "Content Too Large"},
      {431, "Request Header Fields Too Large"},
      {500, "Internal Server Error"},
      {503, "Service Unavailable"},
      {505, "HTTP Version Not Supported"},
  };
  const auto it = kReasons.find(status);
  return std::to_string(status) + " " + (it == kReasons.end() ? "Status" : it->second);
}

}  // namespace ar3l

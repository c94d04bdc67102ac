// HTTPS POST over libcurl for the VLM backends: a pool of connection caches (libcurl multi
// handles) reused across calls, each call a fresh easy handle on one of them (so connections
// and DNS answers are kept alive), connect and total timeouts, TLS verification on. Safe to
// call from many threads at once: each call borrows its own connection cache.
#pragma once

#include <atomic>
#include <chrono>
#include <cstddef>
#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "common/mutex.h"
#include "common/status.h"

namespace ar3l::labeler {

struct HttpClientOptions {
  std::chrono::milliseconds connect_timeout{10'000};
  std::chrono::milliseconds total_timeout{120'000};  // per attempt, body included
  bool verify_tls = true;  // off only for a self-signed local server, never by default
  std::string ca_file;     // extra CA bundle (PEM); empty = the system's
  std::string user_agent = "ar3l-labeler/1";
  // Cap on a response body once decoded (--max-response-bytes): a gzip bomb must not exhaust
  // memory. A longer body aborts the transfer with RESOURCE_EXHAUSTED.
  size_t max_response_bytes = size_t(16) << 20;
};

struct HttpPost {
  std::string url;
  // Request headers. Values may be secrets (API keys): they are never logged or echoed.
  std::vector<std::pair<std::string, std::string>> headers;
  std::string body;
};

struct HttpReply {
  long status = 0;
  std::vector<std::pair<std::string, std::string>> headers;  // names lower-cased
  std::string body;

  // The last header of that lower-case name, or nullptr.
  const std::string* Header(std::string_view lower_case_name) const;
};

class HttpClient {
 public:
  explicit HttpClient(HttpClientOptions options);
  ~HttpClient();
  HttpClient(const HttpClient&) = delete;
  HttpClient& operator=(const HttpClient&) = delete;

  // Any HTTP status is a reply (the caller classifies it). Transport failures are errors:
  // DEADLINE_EXCEEDED for a timeout, UNAVAILABLE for connect/DNS/TLS/reset failures,
  // CANCELLED when `cancel` became true, RESOURCE_EXHAUSTED for a body over
  // max_response_bytes. Messages name the host, never headers or bodies.
  StatusOr<HttpReply> Post(const HttpPost& post, const std::atomic<bool>* cancel = nullptr);
  // A GET of `url` (control and health endpoints), same rules.
  StatusOr<HttpReply> Get(const std::string& url);

  const HttpClientOptions& options() const { return options_; }

 private:
  struct Handle;
  StatusOr<HttpReply> Perform(const HttpPost& request, bool is_get,
                              const std::atomic<bool>* cancel);
  std::unique_ptr<Handle> Borrow();
  void Return(std::unique_ptr<Handle> handle);

  HttpClientOptions options_;
  Mutex mutex_;
  std::vector<std::unique_ptr<Handle>> idle_ AR3L_GUARDED_BY(mutex_);
};

}  // namespace ar3l::labeler

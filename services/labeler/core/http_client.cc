#include "services/labeler/core/http_client.h"

#include <curl/curl.h>

#include <algorithm>
#include <cctype>

namespace ar3l::labeler {
namespace {

void GlobalInitOnce() {
  static std::once_flag once;
  std::call_once(once, [] { curl_global_init(CURL_GLOBAL_DEFAULT); });
}

struct SlistDeleter {
  void operator()(curl_slist* list) const { curl_slist_free_all(list); }
};
using Slist = std::unique_ptr<curl_slist, SlistDeleter>;

struct BodySink {
  std::string* body;
  size_t limit;
  bool over_limit = false;
};

// libcurl hands over decoded bytes (transparent decompression is on), so this bounds what a
// gzip bomb can cost. Returning less than given aborts the transfer (CURLE_WRITE_ERROR).
size_t WriteBody(char* data, size_t size, size_t count, void* user) {
  auto* sink = static_cast<BodySink*>(user);
  const size_t bytes = size * count;
  if (bytes > sink->limit - sink->body->size()) {
    sink->over_limit = true;
    return 0;
  }
  sink->body->append(data, bytes);
  return bytes;
}

size_t WriteHeader(char* data, size_t size, size_t count, void* user) {
  auto* headers = static_cast<std::vector<std::pair<std::string, std::string>>*>(user);
  std::string_view line(data, size * count);
  // A new status line (redirects are off, but "100 Continue" comes first) starts over.
  if (line.rfind("HTTP/", 0) == 0) {
    headers->clear();
    return size * count;
  }
  const size_t colon = line.find(':');
  if (colon == std::string_view::npos) return size * count;
  std::string name(line.substr(0, colon));
  std::transform(name.begin(), name.end(), name.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  std::string_view value = line.substr(colon + 1);
  while (!value.empty() && (value.front() == ' ' || value.front() == '\t')) value.remove_prefix(1);
  while (!value.empty() && (value.back() == '\r' || value.back() == '\n' || value.back() == ' ')) {
    value.remove_suffix(1);
  }
  headers->emplace_back(std::move(name), std::string(value));
  return size * count;
}

int Progress(void* user, curl_off_t, curl_off_t, curl_off_t, curl_off_t) {
  const auto* cancel = static_cast<const std::atomic<bool>*>(user);
  return cancel != nullptr && cancel->load() ? 1 : 0;  // non-zero aborts the transfer
}

// "https://host:port/path" -> "host:port" for error messages (no query, no credentials).
std::string HostOf(const std::string& url) {
  size_t start = url.find("://");
  start = start == std::string::npos ? 0 : start + 3;
  const size_t end = url.find_first_of("/?#", start);
  std::string host = url.substr(start, end == std::string::npos ? std::string::npos : end - start);
  const size_t at = host.rfind('@');
  return at == std::string::npos ? host : host.substr(at + 1);
}

}  // namespace

// A pooled connection cache: the multi handle keeps the connections (and DNS answers) of the
// transfers it ran, and each transfer gets a fresh easy handle. An easy handle is never reused:
// libcurl 7.88 (Debian 12) keeps a pointer to the last header of a handle's previous response,
// and a response whose first header line is folded (" x: y") then unfolds into that freed
// header: heap use after free and a realloc of freed memory (curl#11101, fixed in 8.1.0;
// found by tests/fuzz http_client_reply).
struct HttpClient::Handle {
  struct Deleter {
    void operator()(CURLM* multi) const { curl_multi_cleanup(multi); }
  };
  std::unique_ptr<CURLM, Deleter> multi{curl_multi_init()};
};

const std::string* HttpReply::Header(std::string_view lower_case_name) const {
  for (auto it = headers.rbegin(); it != headers.rend(); ++it) {
    if (it->first == lower_case_name) return &it->second;
  }
  return nullptr;
}

HttpClient::HttpClient(HttpClientOptions options) : options_(std::move(options)) {
  GlobalInitOnce();
}

HttpClient::~HttpClient() = default;

std::unique_ptr<HttpClient::Handle> HttpClient::Borrow() {
  {
    MutexLock lock(&mutex_);
    if (!idle_.empty()) {
      std::unique_ptr<Handle> handle = std::move(idle_.back());
      idle_.pop_back();
      return handle;
    }
  }
  return std::make_unique<Handle>();
}

void HttpClient::Return(std::unique_ptr<Handle> handle) {
  MutexLock lock(&mutex_);
  idle_.push_back(std::move(handle));
}

StatusOr<HttpReply> HttpClient::Post(const HttpPost& post, const std::atomic<bool>* cancel) {
  return Perform(post, /*is_get=*/false, cancel);
}

StatusOr<HttpReply> HttpClient::Get(const std::string& url) {
  HttpPost request;
  request.url = url;
  return Perform(request, /*is_get=*/true, nullptr);
}

namespace {

struct EasyDeleter {
  void operator()(CURL* curl) const { curl_easy_cleanup(curl); }
};

// curl_easy_perform on `multi`'s connections: the transfer's result code.
CURLcode PerformOn(CURLM* multi, CURL* curl) {
  if (curl_multi_add_handle(multi, curl) != CURLM_OK) return CURLE_FAILED_INIT;
  CURLcode result = CURLE_FAILED_INIT;
  for (bool done = false; !done;) {
    int running = 0;
    CURLMcode code = curl_multi_perform(multi, &running);
    int queued = 0;
    while (CURLMsg* message = curl_multi_info_read(multi, &queued)) {
      if (message->msg == CURLMSG_DONE && message->easy_handle == curl) {
        result = message->data.result;
        done = true;
      }
    }
    if (done || code != CURLM_OK || running == 0) break;
    // Wakes for socket activity or curl's own timers (timeouts, progress callback).
    if (curl_multi_poll(multi, nullptr, 0, 1000, nullptr) != CURLM_OK) break;
  }
  curl_multi_remove_handle(multi, curl);
  return result;
}

}  // namespace

StatusOr<HttpReply> HttpClient::Perform(const HttpPost& post, bool is_get,
                                        const std::atomic<bool>* cancel) {
  std::unique_ptr<Handle> handle = Borrow();
  if (!handle->multi) return InternalError("curl_multi_init failed");
  char error_buffer[CURL_ERROR_SIZE] = {0};
  const std::unique_ptr<CURL, EasyDeleter> easy(curl_easy_init());
  if (!easy) return InternalError("curl_easy_init failed");
  CURL* curl = easy.get();

  Slist headers;
  for (const auto& [name, value] : post.headers) {
    const std::string line = name + ": " + value;
    curl_slist* appended = curl_slist_append(headers.get(), line.c_str());
    if (appended == nullptr) return InternalError("out of memory building HTTP headers");
    headers.release();
    headers.reset(appended);
  }
  // No "Expect: 100-continue" round trip for large image bodies.
  curl_slist* appended = curl_slist_append(headers.get(), "Expect:");
  if (appended != nullptr) {
    headers.release();
    headers.reset(appended);
  }

  HttpReply reply;
  BodySink sink{&reply.body, options_.max_response_bytes};
  curl_easy_setopt(curl, CURLOPT_URL, post.url.c_str());
  if (is_get) {
    curl_easy_setopt(curl, CURLOPT_HTTPGET, 1L);
  } else {
    curl_easy_setopt(curl, CURLOPT_POST, 1L);
    curl_easy_setopt(curl, CURLOPT_POSTFIELDS, post.body.data());
    curl_easy_setopt(curl, CURLOPT_POSTFIELDSIZE_LARGE, static_cast<curl_off_t>(post.body.size()));
  }
  curl_easy_setopt(curl, CURLOPT_HTTPHEADER, headers.get());
  curl_easy_setopt(curl, CURLOPT_USERAGENT, options_.user_agent.c_str());
  curl_easy_setopt(curl, CURLOPT_ACCEPT_ENCODING, "");  // whatever libcurl can decode
  curl_easy_setopt(curl, CURLOPT_CONNECTTIMEOUT_MS,
                   static_cast<long>(options_.connect_timeout.count()));
  curl_easy_setopt(curl, CURLOPT_TIMEOUT_MS, static_cast<long>(options_.total_timeout.count()));
  curl_easy_setopt(curl, CURLOPT_NOSIGNAL, 1L);  // threads: no SIGALRM for DNS timeouts
  curl_easy_setopt(curl, CURLOPT_TCP_KEEPALIVE, 1L);
  curl_easy_setopt(curl, CURLOPT_SSL_VERIFYPEER, options_.verify_tls ? 1L : 0L);
  curl_easy_setopt(curl, CURLOPT_SSL_VERIFYHOST, options_.verify_tls ? 2L : 0L);
  if (!options_.ca_file.empty()) curl_easy_setopt(curl, CURLOPT_CAINFO, options_.ca_file.c_str());
  curl_easy_setopt(curl, CURLOPT_PROTOCOLS_STR, "http,https");
  curl_easy_setopt(curl, CURLOPT_FOLLOWLOCATION, 0L);
  curl_easy_setopt(curl, CURLOPT_ERRORBUFFER, error_buffer);
  curl_easy_setopt(curl, CURLOPT_WRITEFUNCTION, WriteBody);
  curl_easy_setopt(curl, CURLOPT_WRITEDATA, &sink);
  // Also refuses a too-long Content-Length up front (the write callback covers the rest).
  curl_easy_setopt(curl, CURLOPT_MAXFILESIZE_LARGE,
                   static_cast<curl_off_t>(options_.max_response_bytes));
  curl_easy_setopt(curl, CURLOPT_HEADERFUNCTION, WriteHeader);
  curl_easy_setopt(curl, CURLOPT_HEADERDATA, &reply.headers);
  curl_easy_setopt(curl, CURLOPT_NOPROGRESS, 0L);
  curl_easy_setopt(curl, CURLOPT_XFERINFOFUNCTION, Progress);
  curl_easy_setopt(curl, CURLOPT_XFERINFODATA, const_cast<std::atomic<bool>*>(cancel));

  const CURLcode code = PerformOn(handle->multi.get(), curl);
  if (code != CURLE_OK) {
    const std::string detail = error_buffer[0] != '\0' ? error_buffer : curl_easy_strerror(code);
    const std::string where =
        std::string(is_get ? "HTTP GET from " : "HTTP POST to ") + HostOf(post.url) + ": ";
    // A failed transfer may leave the connection in any state; a fresh handle is safer.
    if (code == CURLE_ABORTED_BY_CALLBACK) return CancelledError(where + "cancelled");
    if (sink.over_limit || code == CURLE_FILESIZE_EXCEEDED) {
      return ResourceExhaustedError(where + "response body over the limit of " +
                                    std::to_string(options_.max_response_bytes) +
                                    " bytes (--max-response-bytes)");
    }
    if (code == CURLE_OPERATION_TIMEDOUT) return DeadlineExceededError(where + detail);
    return UnavailableError(where + detail);
  }
  curl_easy_getinfo(curl, CURLINFO_RESPONSE_CODE, &reply.status);
  Return(std::move(handle));
  return reply;
}

}  // namespace ar3l::labeler

// The wire formats of the VLM HTTP APIs (../shared/reference/vlm-http-apis.md): building a
// request for one conversation turn and reading the reply, its usage and its errors. No I/O
// here: the backend sends what this builds.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "common/status.h"
#include "services/labeler/core/http_client.h"

namespace ar3l::labeler {

struct VlmImage {
  std::string mime_type;  // "image/png" or "image/jpeg"
  std::string bytes;      // encoded image (not base64)
};

struct ChatTurn {
  bool from_model = false;  // false: the user's turn; true: the model's earlier answer
  std::string text;
};

// One request of a conversation: the first user turn carries both images, each introduced by
// its own text part; turns alternate user / model and end with a user turn.
struct ChatRequest {
  std::string model;
  const VlmImage* first = nullptr;
  const VlmImage* second = nullptr;
  std::vector<ChatTurn> turns;
  int max_output_tokens = 256;
  double temperature = 0;
  std::string system_prompt;  // empty: none is sent
  std::string image_detail;   // OpenAI "low" | "high" | "auto"; empty: not sent
};

// What to do about a reply that is not an answer.
enum class Failure {
  kNone,           // an answer (possibly blocked or empty: see ChatReply)
  kRetryable,      // 408, 429 rate limit, 5xx, 529, timeouts, network: try again later
  kQueryFailed,    // this request cannot succeed (400, 413, 422): fail the query, go on
  kBackendPaused,  // will not heal by waiting (bad key, billing, daily quota, unknown model)
};

struct ChatReply {
  long http_status = 0;
  std::string text;           // the answer's text parts joined
  bool blocked = false;       // safety block / refusal / content filter: no answer given
  std::string block_reason;   // e.g. "SAFETY", "content_filter", "refusal"
  std::string finish_reason;  // as the provider spells it
  uint32_t input_tokens = 0;
  uint32_t output_tokens = 0;

  Failure failure = Failure::kNone;
  StatusCode failure_code = StatusCode::kOk;             // the gRPC code a caller should see
  std::string failure_reason;                            // provider's message, API keys redacted
  bool rate_limited = false;                             // HTTP 429 (any kind)
  std::optional<std::chrono::milliseconds> retry_after;  // the server's hint, when given
};

class WireFormat {
 public:
  virtual ~WireFormat() = default;
  virtual const char* name() const = 0;  // "gemini", "openai", "anthropic"
  virtual std::string default_base_url() const = 0;
  virtual HttpPost BuildRequest(const ChatRequest& request, const std::string& base_url,
                                const std::string& api_key) const = 0;
  virtual ChatReply ParseReply(const HttpReply& reply) const = 0;
};

// "gemini", "openai" or "anthropic"; INVALID_ARGUMENT otherwise.
StatusOr<std::unique_ptr<WireFormat>> MakeWireFormat(std::string_view backend);

// Shared pieces of the formats, exposed for tests.
namespace wire {
// HTTP status -> failure kind and gRPC code when the body says nothing more specific.
void ClassifyHttpStatus(long status, ChatReply& reply);
// Retry hints are clamped to this: far above any --max-retry-hint-ms (so a huge hint still
// means "give up"), and small enough that now() + hint cannot overflow.
inline constexpr std::chrono::milliseconds kLongestRetryHint = std::chrono::hours(24 * 365);
// Retry hints from headers: retry-after-ms (milliseconds, may be fractional), then retry-after
// (seconds, or an HTTP date). Non-numbers, negatives, inf and nan are no hint.
std::optional<std::chrono::milliseconds> RetryAfterFromHeaders(const HttpReply& reply);
// A protobuf Duration string as Gemini's RetryInfo.retryDelay spells it: "48s", "45.8s".
std::optional<std::chrono::milliseconds> ParseDurationString(std::string_view text);
// Removes anything that looks like an API key (the exact key, sk-..., AIza..., sk-ant-...).
std::string RedactSecrets(std::string text, const std::string& api_key = "");
// Joins base URL and path with exactly one slash.
std::string JoinUrl(const std::string& base, std::string_view path);
}  // namespace wire

}  // namespace ar3l::labeler

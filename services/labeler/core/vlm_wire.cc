#include "services/labeler/core/vlm_wire.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <ctime>
#include <nlohmann/json.hpp>

#include "common/codec.h"
#include "services/labeler/core/prompts.h"

namespace ar3l::labeler {
namespace {

using nlohmann::json;
using std::chrono::milliseconds;

// ---- shared helpers -------------------------------------------------------------------------

// Real replies nest fewer than 10 levels. nlohmann parses any depth iteratively, but copying
// a parsed value recurses once per level: a 2 MB body of 1,000,000 '[' overflowed the stack.
constexpr int kMaxJsonDepth = 64;

// Whether objects and arrays in `text` nest deeper than `limit`, counting brackets outside
// strings. Linear and allocation-free, so a deep body is refused before any DOM is built.
bool NestedDeeperThan(std::string_view text, int limit) {
  int depth = 0;
  bool in_string = false;
  for (size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (in_string) {
      if (c == '\\') {
        ++i;  // the escaped character cannot end the string
      } else if (c == '"') {
        in_string = false;
      }
    } else if (c == '"') {
      in_string = true;
    } else if (c == '{' || c == '[') {
      if (++depth > limit) return true;
    } else if ((c == '}' || c == ']') && depth > 0) {
      --depth;
    }
  }
  return false;
}

struct ParsedBody {
  json value;             // a discarded value when the body is not JSON or too deep
  bool too_deep = false;  // refused unparsed: nested deeper than kMaxJsonDepth
};

const char* const kTooDeep = "JSON nested deeper than 64 levels";

ParsedBody ParseJsonBody(const std::string& body) {
  static_assert(kMaxJsonDepth == 64, "keep kTooDeep in step");
  ParsedBody parsed;
  if (NestedDeeperThan(body, kMaxJsonDepth)) {
    parsed.too_deep = true;
    return parsed;
  }
  parsed.value = json::parse(body, /*cb=*/nullptr, /*allow_exceptions=*/false);
  return parsed;
}

// object[key] by reference (null when absent): values are never copied, see kMaxJsonDepth.
const json& MemberOrNull(const json& object, const char* key) {
  static const json kNull;
  if (!object.is_object()) return kNull;
  auto it = object.find(key);
  return it != object.end() ? *it : kNull;
}

std::string StringAt(const json& object, const char* key) {
  if (!object.is_object()) return "";
  auto it = object.find(key);
  return it != object.end() && it->is_string() ? it->get<std::string>() : "";
}

uint32_t UintAt(const json& object, const char* key) {
  if (!object.is_object()) return 0;
  auto it = object.find(key);
  if (it == object.end() || !it->is_number()) return 0;
  const double value = it->get<double>();
  return value > 0 && value < 4e9 ? static_cast<uint32_t>(value) : 0;
}

// A reply that is not JSON (or not the expected shape) after a 2xx: the server misbehaved,
// and trying again may well help.
void MarkMalformed(ChatReply& reply, const std::string& what) {
  reply.failure = Failure::kRetryable;
  reply.failure_code = StatusCode::kUnavailable;
  reply.failure_reason = "malformed response from the VLM API (" + what + ")";
}

void FinishErrorReply(ChatReply& reply, const ParsedBody& parsed,
                      const std::string& provider_message) {
  wire::ClassifyHttpStatus(reply.http_status, reply);
  std::string reason = "HTTP " + std::to_string(reply.http_status);
  if (!provider_message.empty()) reason += ": " + wire::RedactSecrets(provider_message);
  if (parsed.too_deep) reason += std::string(" (error body ignored: ") + kTooDeep + ")";
  reply.failure_reason = reason;
}

// ---- reading a reply: one skeleton, the providers' differences in a ReplyShape -----------

// What differs between the providers' replies; ParseJsonReply does the rest.
// The provider withheld the answer (a safety block, a refusal), for `reason`.
void MarkBlocked(ChatReply& reply, std::string reason) {
  reply.blocked = true;
  reply.block_reason = std::move(reason);
}

struct ReplyShape {
  // The error: body["error"]; its message, or the error itself when it is a string
  // (`error_may_be_text`: some OpenAI-compatible servers send {"error": "text"}).
  bool error_may_be_text = false;
  // What the provider's error adds to the HTTP status's classification (after the message).
  void (*read_error)(const json& error, ChatReply& reply) = nullptr;
  // body[usage_key]: the input tokens and the output tokens are the sums of these members.
  const char* usage_key = "usage";
  std::vector<const char*> input_tokens;
  std::vector<const char*> output_tokens;
  // Fills text, finish_reason and any block the body states; returns nullptr, or what is
  // missing when the body does not have the expected shape.
  const char* (*read_answer)(const json& body, ChatReply& reply) = nullptr;
  // Finish reasons that, with no answer text, mean a block (block_reason = the reason).
  std::vector<std::string> blocking_finishes;
};

uint32_t SumOf(const json& object, const std::vector<const char*>& keys) {
  uint32_t sum = 0;
  for (const char* key : keys) sum += UintAt(object, key);
  return sum;
}

ChatReply ParseJsonReply(const HttpReply& http, const ReplyShape& shape) {
  ChatReply reply;
  reply.http_status = http.status;
  const ParsedBody parsed = ParseJsonBody(http.body);
  const json& body = parsed.value;
  if (http.status / 100 != 2) {
    const json& error = MemberOrNull(body, "error");
    FinishErrorReply(reply, parsed,
                     shape.error_may_be_text && error.is_string() ? error.get<std::string>()
                                                                  : StringAt(error, "message"));
    shape.read_error(error, reply);
    if (!reply.retry_after) reply.retry_after = wire::RetryAfterFromHeaders(http);
    return reply;
  }
  if (!body.is_object()) {
    MarkMalformed(reply, parsed.too_deep ? kTooDeep : "not JSON");
    return reply;
  }
  if (auto usage = body.find(shape.usage_key); usage != body.end()) {
    reply.input_tokens = SumOf(*usage, shape.input_tokens);
    reply.output_tokens = SumOf(*usage, shape.output_tokens);
  }
  if (const char* missing = shape.read_answer(body, reply)) {
    MarkMalformed(reply, missing);
    return reply;
  }
  if (reply.text.empty() && std::count(shape.blocking_finishes.begin(),
                                       shape.blocking_finishes.end(), reply.finish_reason) > 0) {
    MarkBlocked(reply, reply.finish_reason);
  }
  return reply;
}

// The conversation as OpenAI and Anthropic both spell it: user turns are content arrays whose
// first one carries "This is Image 1:", image, "This is Image 2:", image, then the question;
// the model's answers are assistant turns with plain text.
template <typename ImagePart>
void AppendTurns(const ChatRequest& request, ImagePart image_part, json& messages) {
  for (size_t i = 0; i < request.turns.size(); ++i) {
    const ChatTurn& turn = request.turns[i];
    if (turn.from_model) {
      messages.push_back({{"role", "assistant"}, {"content", turn.text}});
      continue;
    }
    json content = json::array();
    if (i == 0) {
      content.push_back({{"type", "text"}, {"text", kImage1Intro}});
      content.push_back(image_part(*request.first));
      content.push_back({{"type", "text"}, {"text", kImage2Intro}});
      content.push_back(image_part(*request.second));
    }
    content.push_back({{"type", "text"}, {"text", turn.text}});
    messages.push_back({{"role", "user"}, {"content", content}});
  }
}

// A JSON POST to `url` with the provider's `extra_headers`, and the key in `key_header` (as
// `key_prefix` + key) when a key is set: a local server may need none.
HttpPost JsonPost(std::string url, std::vector<std::pair<std::string, std::string>> extra_headers,
                  const char* key_header, const std::string& key_prefix, const std::string& api_key,
                  const json& body) {
  HttpPost post;
  post.url = std::move(url);
  post.headers = {{"Content-Type", "application/json"}};
  for (auto& header : extra_headers) post.headers.push_back(std::move(header));
  if (!api_key.empty()) post.headers.emplace_back(key_header, key_prefix + api_key);
  post.body = body.dump();
  return post;
}

// A provider that answers JSON: its reply is read by the one skeleton (ParseJsonReply), with
// the provider's ReplyShape.
class JsonWireFormat : public WireFormat {
 public:
  explicit JsonWireFormat(const ReplyShape& shape) : shape_(shape) {}
  ChatReply ParseReply(const HttpReply& http) const final { return ParseJsonReply(http, shape_); }

 private:
  const ReplyShape& shape_;
};

// ---- Gemini generateContent -----------------------------------------------------------------

class GeminiFormat final : public JsonWireFormat {
 public:
  GeminiFormat() : JsonWireFormat(kReplyShape) {}
  const char* name() const override { return "gemini"; }
  std::string default_base_url() const override {
    return "https://generativelanguage.googleapis.com";
  }

  HttpPost BuildRequest(const ChatRequest& request, const std::string& base_url,
                        const std::string& api_key) const override {
    json contents = json::array();
    for (size_t i = 0; i < request.turns.size(); ++i) {
      const ChatTurn& turn = request.turns[i];
      json parts = json::array();
      if (i == 0) {
        parts.push_back({{"text", kImage1Intro}});
        parts.push_back(InlineData(*request.first));
        parts.push_back({{"text", kImage2Intro}});
        parts.push_back(InlineData(*request.second));
      }
      parts.push_back({{"text", turn.text}});
      contents.push_back({{"role", turn.from_model ? "model" : "user"}, {"parts", parts}});
    }
    json body = {
        {"contents", contents},
        {"generationConfig",
         {{"temperature", request.temperature}, {"maxOutputTokens", request.max_output_tokens}}}};
    if (!request.system_prompt.empty()) {
      body["systemInstruction"] = {{"parts", json::array({{{"text", request.system_prompt}}})}};
    }
    return JsonPost(wire::JoinUrl(base_url, "/v1beta/models/" + request.model + ":generateContent"),
                    {}, "x-goog-api-key", "", api_key, body);
  }

 private:
  static json InlineData(const VlmImage& image) {
    return {{"inline_data", {{"mime_type", image.mime_type}, {"data", Base64Encode(image.bytes)}}}};
  }

  static void ReadError(const json& error, ChatReply& reply) {
    const std::string status = StringAt(error, "status");
    if (!status.empty()) reply.failure_reason += " (" + status + ")";
    if (const json& details = MemberOrNull(error, "details"); details.is_array()) {
      for (const json& detail : details) {
        const std::string type = StringAt(detail, "@type");
        if (type.find("RetryInfo") != std::string::npos) {
          reply.retry_after = wire::ParseDurationString(StringAt(detail, "retryDelay"));
        }
        const json& violations = MemberOrNull(detail, "violations");
        if (type.find("QuotaFailure") != std::string::npos && violations.is_array()) {
          for (const json& violation : violations) {
            const std::string quota = StringAt(violation, "quotaId");
            if (quota.find("PerDay") != std::string::npos) {
              reply.failure = Failure::kBackendPaused;
              reply.failure_code = StatusCode::kResourceExhausted;
              reply.failure_reason += "; daily quota exhausted (" + quota + ")";
            }
          }
        }
      }
    }
  }

  static const char* ReadAnswer(const json& body, ChatReply& reply) {
    if (auto feedback = body.find("promptFeedback"); feedback != body.end()) {
      const std::string block = StringAt(*feedback, "blockReason");
      if (!block.empty()) {
        MarkBlocked(reply, block);
        return nullptr;
      }
    }
    auto candidates = body.find("candidates");
    if (candidates == body.end() || !candidates->is_array() || candidates->empty()) {
      return "no candidates";
    }
    const json& candidate = (*candidates)[0];
    reply.finish_reason = StringAt(candidate, "finishReason");
    if (auto content = candidate.find("content");
        content != candidate.end() && content->is_object()) {
      if (auto parts = content->find("parts"); parts != content->end() && parts->is_array()) {
        for (const json& part : *parts) {
          // Thought summaries are not the answer.
          if (part.is_object() && part.value("thought", false)) continue;
          reply.text += StringAt(part, "text");
        }
      }
    }
    return nullptr;
  }

  inline static const ReplyShape kReplyShape = {
      /*error_may_be_text=*/false,
      ReadError,
      "usageMetadata",
      {"promptTokenCount"},
      {"candidatesTokenCount", "thoughtsTokenCount"},  // thinking tokens are billed as output
      ReadAnswer,
      {"SAFETY", "RECITATION", "BLOCKLIST", "PROHIBITED_CONTENT"},
  };
};

// ---- OpenAI chat completions (and compatible local servers) ---------------------------------

class OpenAiFormat final : public JsonWireFormat {
 public:
  OpenAiFormat() : JsonWireFormat(kReplyShape) {}
  const char* name() const override { return "openai"; }
  std::string default_base_url() const override { return "https://api.openai.com"; }

  HttpPost BuildRequest(const ChatRequest& request, const std::string& base_url,
                        const std::string& api_key) const override {
    json messages = json::array();
    if (!request.system_prompt.empty()) {
      messages.push_back({{"role", "system"}, {"content", request.system_prompt}});
    }
    AppendTurns(
        request, [&](const VlmImage& image) { return ImageUrl(image, request.image_detail); },
        messages);
    // OpenAI wants max_completion_tokens; vLLM, Ollama, llama.cpp and older servers read
    // max_tokens: send both (OpenAI accepts both for non-reasoning models).
    json body = {{"model", request.model},
                 {"messages", messages},
                 {"temperature", request.temperature},
                 {"max_completion_tokens", request.max_output_tokens},
                 {"max_tokens", request.max_output_tokens}};
    return JsonPost(wire::JoinUrl(base_url, "/v1/chat/completions"), {}, "Authorization", "Bearer ",
                    api_key, body);
  }

 private:
  static json ImageUrl(const VlmImage& image, const std::string& detail) {
    json url = {{"url", "data:" + image.mime_type + ";base64," + Base64Encode(image.bytes)}};
    if (!detail.empty()) url["detail"] = detail;
    return {{"type", "image_url"}, {"image_url", url}};
  }

  static void ReadError(const json& error, ChatReply& reply) {
    const std::string code = StringAt(error, "code");
    const std::string type = StringAt(error, "type");
    if (code == "insufficient_quota" || type == "insufficient_quota") {
      reply.failure = Failure::kBackendPaused;
      reply.failure_code = StatusCode::kResourceExhausted;
      reply.failure_reason += " (insufficient_quota: billing)";
    } else if (code == "invalid_api_key") {
      reply.failure = Failure::kBackendPaused;
      reply.failure_code = StatusCode::kFailedPrecondition;
    }
  }

  static const char* ReadAnswer(const json& body, ChatReply& reply) {
    auto choices = body.find("choices");
    if (choices == body.end() || !choices->is_array() || choices->empty() ||
        !(*choices)[0].is_object()) {
      return "no choices";
    }
    const json& choice = (*choices)[0];
    reply.finish_reason = StringAt(choice, "finish_reason");
    const json& message = MemberOrNull(choice, "message");
    if (message.is_object()) {
      const json& content = MemberOrNull(message, "content");
      if (content.is_string()) {
        reply.text = content.get<std::string>();
      } else if (content.is_array()) {  // some servers return content parts
        for (const json& part : content) reply.text += StringAt(part, "text");
      }
      const std::string refusal = StringAt(message, "refusal");
      if (reply.text.empty() && !refusal.empty()) {
        MarkBlocked(reply, "refusal");
      }
    }
    return nullptr;
  }

  inline static const ReplyShape kReplyShape = {
      /*error_may_be_text=*/true,  // some compatible servers send {"error": "text"}
      ReadError,
      "usage",
      {"prompt_tokens"},
      {"completion_tokens"},
      ReadAnswer,
      {"content_filter"},
  };
};

// ---- Anthropic messages ---------------------------------------------------------------------

class AnthropicFormat final : public JsonWireFormat {
 public:
  AnthropicFormat() : JsonWireFormat(kReplyShape) {}
  const char* name() const override { return "anthropic"; }
  std::string default_base_url() const override { return "https://api.anthropic.com"; }

  HttpPost BuildRequest(const ChatRequest& request, const std::string& base_url,
                        const std::string& api_key) const override {
    json messages = json::array();
    AppendTurns(request, ImageBlock, messages);  // images before the question text
    json body = {{"model", request.model},
                 {"max_tokens", request.max_output_tokens},
                 {"temperature", request.temperature},
                 {"messages", messages}};
    if (!request.system_prompt.empty()) body["system"] = request.system_prompt;
    return JsonPost(wire::JoinUrl(base_url, "/v1/messages"), {{"anthropic-version", "2023-06-01"}},
                    "x-api-key", "", api_key, body);
  }

 private:
  static json ImageBlock(const VlmImage& image) {
    return {{"type", "image"},
            {"source",
             {{"type", "base64"},
              {"media_type", image.mime_type},
              {"data", Base64Encode(image.bytes)}}}};
  }

  static void ReadError(const json& error, ChatReply& reply) {
    const std::string type = StringAt(error, "type");
    if (!type.empty()) reply.failure_reason += " (" + type + ")";
    if (type == "billing_error" ||
        StringAt(error, "message").find("credit balance") != std::string::npos) {
      reply.failure = Failure::kBackendPaused;
      reply.failure_code = StatusCode::kResourceExhausted;
    }
  }

  static const char* ReadAnswer(const json& body, ChatReply& reply) {
    reply.finish_reason = StringAt(body, "stop_reason");
    auto content = body.find("content");
    if (content == body.end() || !content->is_array()) return "no content";
    for (const json& block : *content) {
      if (StringAt(block, "type") == "text") reply.text += StringAt(block, "text");
    }
    if (reply.finish_reason == "refusal") {
      MarkBlocked(reply, "refusal");
    }
    return nullptr;
  }

  inline static const ReplyShape kReplyShape = {
      /*error_may_be_text=*/false,
      ReadError,
      "usage",
      {"input_tokens", "cache_read_input_tokens", "cache_creation_input_tokens"},
      {"output_tokens"},
      ReadAnswer,
      {},  // a refusal blocks even with text: ReadAnswer
  };
};

}  // namespace

StatusOr<std::unique_ptr<WireFormat>> MakeWireFormat(std::string_view backend) {
  if (backend == "gemini") return std::unique_ptr<WireFormat>(std::make_unique<GeminiFormat>());
  if (backend == "openai") return std::unique_ptr<WireFormat>(std::make_unique<OpenAiFormat>());
  if (backend == "anthropic") {
    return std::unique_ptr<WireFormat>(std::make_unique<AnthropicFormat>());
  }
  return InvalidArgumentError("unknown VLM backend \"" + std::string(backend) +
                              "\" (expected gemini, openai, anthropic or scripted)");
}

namespace wire {

void ClassifyHttpStatus(long status, ChatReply& reply) {
  reply.rate_limited = status == 429;
  switch (status) {
    case 408:
    case 409:
    case 429:
    case 500:
    case 502:
    case 503:
    case 504:
    case 529:
      reply.failure = Failure::kRetryable;
      reply.failure_code =
          status == 429 ? StatusCode::kResourceExhausted : StatusCode::kUnavailable;
      return;
    case 401:
    case 403:
      reply.failure = Failure::kBackendPaused;  // a bad key or missing permission stays bad
      reply.failure_code = StatusCode::kFailedPrecondition;
      return;
    case 404:
      reply.failure = Failure::kBackendPaused;  // unknown model or wrong base URL
      reply.failure_code = StatusCode::kFailedPrecondition;
      return;
    default:
      if (status >= 500) {
        reply.failure = Failure::kRetryable;
        reply.failure_code = StatusCode::kUnavailable;
      } else {
        reply.failure = Failure::kQueryFailed;
        reply.failure_code = StatusCode::kInvalidArgument;
      }
  }
}

namespace {

// A whole string that is one finite number >= 0, or nothing ("inf", "nan", "-5", "5x").
std::optional<double> NonNegativeNumber(std::string_view text) {
  const std::string number(text);
  char* end = nullptr;
  const double value = std::strtod(number.c_str(), &end);
  if (end == number.c_str() || *end != '\0' || !std::isfinite(value) || value < 0) {
    return std::nullopt;
  }
  return value;
}

// Rounds up to whole milliseconds, clamped before the conversion: a double beyond int64's
// range (1e300 s) is undefined behaviour to convert and came out as INT64_MIN, a negative wait
// that slipped under max_server_hint.
milliseconds ClampedMilliseconds(double ms) {
  const double longest = static_cast<double>(kLongestRetryHint.count());
  return ms >= longest ? kLongestRetryHint : milliseconds(static_cast<int64_t>(std::ceil(ms)));
}

}  // namespace

std::optional<milliseconds> ParseDurationString(std::string_view text) {
  while (!text.empty() && std::isspace(static_cast<unsigned char>(text.back())))
    text.remove_suffix(1);
  if (text.empty() || text.back() != 's') return std::nullopt;
  text.remove_suffix(1);
  const std::optional<double> seconds = NonNegativeNumber(text);
  if (!seconds) return std::nullopt;
  return ClampedMilliseconds(*seconds * 1000);
}

std::optional<milliseconds> RetryAfterFromHeaders(const HttpReply& reply) {
  if (const std::string* ms = reply.Header("retry-after-ms")) {
    if (const std::optional<double> value = NonNegativeNumber(*ms)) {
      return ClampedMilliseconds(*value);
    }
  }
  if (const std::string* after = reply.Header("retry-after")) {
    if (const std::optional<double> seconds = NonNegativeNumber(*after)) {
      return ClampedMilliseconds(*seconds * 1000);
    }
    std::tm tm{};
    if (strptime(after->c_str(), "%a, %d %b %Y %H:%M:%S GMT", &tm) != nullptr) {
      const time_t when = timegm(&tm);
      const time_t now = std::time(nullptr);
      return ClampedMilliseconds(when > now ? (double(when) - double(now)) * 1000 : 0);
    }
  }
  return std::nullopt;
}

std::string RedactSecrets(std::string text, const std::string& api_key) {
  static constexpr std::string_view kRedacted = "[redacted]";
  // One pass each, building a new string: no std::regex (it recursed once per matched
  // character and overflowed the stack on long key-like messages) and no repeated replace().
  if (api_key.size() >= 4) {
    std::string out;
    out.reserve(text.size());
    size_t from = 0;
    for (size_t at = text.find(api_key); at != std::string::npos; at = text.find(api_key, from)) {
      out.append(text, from, at - from).append(kRedacted);
      from = at + api_key.size();
    }
    out.append(text, from, std::string::npos);
    text = std::move(out);
  }
  // What the old pattern matched: sk-[A-Za-z0-9_\-*]{6,} or AIza[0-9A-Za-z_\-]{10,}, leftmost
  // and greedy. A failed candidate only looks at fewer than 10 characters, so this is linear.
  auto alnum_dash = [](char c) {  // ASCII only, whatever the locale
    return (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_' ||
           c == '-';
  };
  auto sk_char = [&](char c) { return alnum_dash(c) || c == '*'; };
  auto run = [&](size_t start, auto in_class) {
    size_t end = start;
    while (end < text.size() && in_class(text[end])) ++end;
    return end;
  };
  std::string out;
  out.reserve(text.size());
  const std::string_view view(text);
  size_t i = 0;
  while (i < text.size()) {
    size_t end = i;
    if (view.substr(i, 3) == "sk-") {
      end = run(i + 3, sk_char);
      if (end - (i + 3) < 6) end = i;
    } else if (view.substr(i, 4) == "AIza") {
      end = run(i + 4, alnum_dash);
      if (end - (i + 4) < 10) end = i;
    }
    if (end > i) {
      out.append(kRedacted);
      i = end;
    } else {
      out += text[i++];
    }
  }
  return out;
}

std::string JoinUrl(const std::string& base, std::string_view path) {
  std::string url = base;
  while (!url.empty() && url.back() == '/') url.pop_back();
  // A base that already ends in the version segment ("http://localhost:11434/v1") is common
  // for OpenAI-compatible servers: do not repeat it.
  if (path.rfind("/v1/", 0) == 0 && url.size() >= 3 && url.compare(url.size() - 3, 3, "/v1") == 0) {
    path.remove_prefix(3);
  }
  if (path.empty() || path.front() != '/') url += '/';
  url += path;
  return url;
}

}  // namespace wire
}  // namespace ar3l::labeler

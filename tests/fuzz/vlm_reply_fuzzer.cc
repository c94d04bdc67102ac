// The VLM reply parsers (services/labeler/core/vlm_wire.cc): Gemini, OpenAI and Anthropic
// ParseReply on any status, headers and body, and through them RedactSecrets, the JSON depth
// guard and the retry hints (Gemini retryDelay, retry-after-ms, Retry-After).
//
// Input, as text:
//   <gemini|openai|anthropic> <http status>\n
//   <header name>: <value>\n ...        (names lower-cased, as the HTTP client hands them)
//   \n
//   <body, after fuzz::Expand: 0xFE hi lo unit 0xFF repeats unit>
#include <algorithm>
#include <cctype>
#include <cstdlib>

#include "services/labeler/core/vlm_wire.h"
#include "tests/fuzz/fuzz_support.h"

using namespace ar3l;
using namespace ar3l::labeler;

namespace {

const WireFormat* Format(std::string_view name) {
  static const auto gemini = MakeWireFormat("gemini");
  static const auto openai = MakeWireFormat("openai");
  static const auto anthropic = MakeWireFormat("anthropic");
  if (name == "gemini") return gemini->get();
  if (name == "openai") return openai->get();
  if (name == "anthropic") return anthropic->get();
  return nullptr;
}

std::string_view Trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r'))
    s.remove_suffix(1);
  return s;
}

// Whether objects and arrays nest deeper than 64 levels, brackets inside strings not counted
// (the parsers refuse such bodies before building any DOM). Stops at level 65.
bool DeeperThan64(std::string_view text) {
  int depth = 0;
  bool in_string = false;
  for (size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (in_string) {
      if (c == '\\') {
        ++i;
      } else if (c == '"') {
        in_string = false;
      }
    } else if (c == '"') {
      in_string = true;
    } else if (c == '{' || c == '[') {
      if (++depth > 64) return true;
    } else if ((c == '}' || c == ']') && depth > 0) {
      --depth;
    }
  }
  return false;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  std::string_view rest;
  std::string_view first = fuzz::FirstLine(fuzz::AsText(data, size), &rest);
  const size_t space = first.find(' ');
  const WireFormat* format = Format(first.substr(0, space));
  if (format == nullptr) return -1;  // not worth keeping in the corpus

  HttpReply http;
  http.status = 200;
  if (space != std::string_view::npos) {
    const std::string status(Trim(first.substr(space + 1)));
    http.status = std::strtol(status.c_str(), nullptr, 10);
  }
  while (!rest.empty()) {
    std::string_view line = fuzz::FirstLine(rest, &rest);
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    if (line.empty()) break;
    const size_t colon = line.find(':');
    if (colon == std::string_view::npos) continue;
    std::string name(line.substr(0, colon));
    std::transform(name.begin(), name.end(), name.begin(),
                   [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
    http.headers.emplace_back(std::move(name), std::string(Trim(line.substr(colon + 1))));
  }
  http.body = fuzz::Expand(rest, size_t(2) << 20);  // 1M levels of JSON fit

  const ChatReply reply = format->ParseReply(http);

  FUZZ_CHECK(reply.http_status == http.status);
  if (reply.retry_after) {
    // A hint is a wait: never negative, never beyond the clamp (1e300s was INT64_MIN ms).
    FUZZ_CHECK(reply.retry_after->count() >= 0);
    FUZZ_CHECK(*reply.retry_after <= wire::kLongestRetryHint);
  }
  if (http.status / 100 != 2) FUZZ_CHECK(reply.failure != Failure::kNone);
  if (reply.failure == Failure::kNone) {
    FUZZ_CHECK(reply.failure_code == StatusCode::kOk);
  } else {
    FUZZ_CHECK(reply.failure_code != StatusCode::kOk);
    FUZZ_CHECK(!reply.failure_reason.empty());
  }
  if (reply.blocked) FUZZ_CHECK(!reply.block_reason.empty());
  if (DeeperThan64(http.body)) {  // refused unparsed, and said so
    FUZZ_CHECK(reply.failure != Failure::kNone && reply.text.empty());
    FUZZ_CHECK(reply.failure_reason.find("JSON nested deeper than 64 levels") != std::string::npos);
  }
  return 0;
}

// The shared pieces of the VLM wire formats (services/labeler/core/vlm_wire.h), called directly:
// retry hints (ParseDurationString, RetryAfterFromHeaders), RedactSecrets, JoinUrl.
//
// Input: a first byte picking the function, then
//   'D' <duration text>                        ParseDurationString ("48s", "1e300s")
//   'H' <name: value>\n...                     RetryAfterFromHeaders (retry-after-ms, retry-after)
//   'R' <api key>\n<text, after fuzz::Expand>  RedactSecrets
//   'J' <base url>\n<path>                     JoinUrl
#include <cmath>
#include <cstdlib>

#include "services/labeler/core/vlm_wire.h"
#include "tests/fuzz/fuzz_support.h"

using namespace ar3l;
using namespace ar3l::labeler;

namespace {

void CheckHint(const std::optional<std::chrono::milliseconds>& hint) {
  if (!hint) return;
  FUZZ_CHECK(hint->count() >= 0);
  FUZZ_CHECK(*hint <= wire::kLongestRetryHint);
}

bool AlnumDash(char c) {
  return (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_' ||
         c == '-';
}

// Whether `piece` still holds what RedactSecrets promises to remove: sk-[A-Za-z0-9_\-*]{6,} or
// AIza[0-9A-Za-z_\-]{10,} (checked independently of the implementation, in linear time), or
// the key.
bool HoldsSecret(std::string_view piece, const std::string& key) {
  if (!key.empty() && piece.find(key) != std::string_view::npos) return true;
  // Run lengths of both character classes from each position, right to left.
  size_t sk_run = 0, alnum_run = 0;
  for (size_t i = piece.size(); i-- > 0;) {
    const char c = piece[i];
    alnum_run = AlnumDash(c) ? alnum_run + 1 : 0;
    sk_run = AlnumDash(c) || c == '*' ? sk_run + 1 : 0;
    // Here the runs start at i; a key begins 3 or 4 characters before its run.
    if (i >= 3 && piece.substr(i - 3, 3) == "sk-" && sk_run >= 6) return true;
    if (i >= 4 && piece.substr(i - 4, 4) == "AIza" && alnum_run >= 10) return true;
  }
  return false;
}

void FuzzRedact(std::string_view input) {
  std::string_view rest;
  // Keys are short (find() is O(text * key) at worst, for the code and for this check alike).
  const std::string key(fuzz::FirstLine(input, &rest).substr(0, 64));
  const std::string text = fuzz::Expand(rest, size_t(64) << 10);
  const std::string out = wire::RedactSecrets(text, key);
  // The key is checked in what is left between the markers, and only for a key that looks
  // like one (a key that spells part of "[redacted]" would match the marker itself).
  bool real_key = key.size() >= 4;
  for (char c : key) real_key = real_key && AlnumDash(c);
  static constexpr std::string_view kMarker = "[redacted]";
  size_t from = 0;
  for (;;) {
    const size_t at = out.find(kMarker, from);
    const std::string_view piece =
        std::string_view(out).substr(from, at == std::string::npos ? std::string::npos : at - from);
    FUZZ_CHECK(!HoldsSecret(piece, real_key ? key : ""));
    if (at == std::string::npos) break;
    from = at + kMarker.size();
  }
  FUZZ_CHECK(out.size() <= text.size() + kMarker.size() * (text.size() / 4 + 1));
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return -1;
  const std::string_view input = fuzz::AsText(data + 1, size - 1);
  switch (data[0]) {
    case 'D': {
      const auto hint = wire::ParseDurationString(input);
      CheckHint(hint);
      // A plain finite number of seconds is always a hint.
      const std::string text(input);
      if (!text.empty() && text.back() == 's' &&
          text.find_first_of(" \t\n\v\f\r") == std::string::npos) {
        const std::string number = text.substr(0, text.size() - 1);
        char* end = nullptr;
        const double seconds = std::strtod(number.c_str(), &end);
        if (!number.empty() && end == number.c_str() + number.size() && std::isfinite(seconds) &&
            seconds >= 0) {
          FUZZ_CHECK(hint.has_value());
        }
      }
      break;
    }
    case 'H': {
      HttpReply reply;
      std::string_view rest = input;
      while (!rest.empty()) {
        const std::string_view line = fuzz::FirstLine(rest, &rest);
        const size_t colon = line.find(':');
        if (colon == std::string_view::npos) continue;
        std::string_view value = line.substr(colon + 1);
        while (!value.empty() && value.front() == ' ') value.remove_prefix(1);
        reply.headers.emplace_back(std::string(line.substr(0, colon)), std::string(value));
      }
      CheckHint(wire::RetryAfterFromHeaders(reply));
      break;
    }
    case 'R': FuzzRedact(input); break;
    case 'J': {
      std::string_view path;
      const std::string base(fuzz::FirstLine(input, &path));
      const std::string url = wire::JoinUrl(base, path);
      std::string trimmed = base;
      while (!trimmed.empty() && trimmed.back() == '/') trimmed.pop_back();
      FUZZ_CHECK(url.compare(0, trimmed.size(), trimmed) == 0);
      FUZZ_CHECK(url.size() > trimmed.size() && url[trimmed.size()] == '/');
      break;
    }
    default: return -1;
  }
  return 0;
}

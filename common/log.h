// Structured logs: one JSON object per line on stderr, e.g.
//   {"ts_ms":1765540000000,"level":"info","component":"labeler","event":"serving","port":50061}
// Members in this order: ts_ms, level, component, event, then the fields in the order given.
// One process-wide spdlog logger with one stderr sink: each line is written whole (one write,
// flushed) under the sink's mutex, so lines of several threads never interleave.
// Never pass secrets (API keys, tokens) in the fields.
//
// Prefer the typed fields; they quote and escape strings themselves:
//   LogEvent("labeler", "warning", "lease_failed", {{"server", address}, {"error", message}});
//   LogEvent("labeler", "info", "serving", {{"port", 50061}});
#pragma once

#include <initializer_list>
#include <string>
#include <string_view>
#include <type_traits>

namespace ar3l {

// One member of a log line: `"key":value`. Strings become JSON strings (escaped like
// JsonQuoted), integers and finite doubles JSON numbers (NaN and infinities `null`), bools
// true/false. `key` is quoted and escaped too.
class LogField {
 public:
  LogField(const char* key, const char* value);  // nullptr is logged as null
  LogField(const char* key, std::string_view value);
  LogField(const char* key, const std::string& value) : LogField(key, std::string_view(value)) {}
  LogField(const char* key, bool value);
  LogField(const char* key, double value);
  LogField(const char* key, float value) : LogField(key, static_cast<double>(value)) {}
  // Every integer type but bool and the character types (a char is more likely a mistake).
  template <typename T,
            std::enable_if_t<std::is_integral_v<T> && !std::is_same_v<T, bool> &&
                                 !std::is_same_v<T, char> && !std::is_same_v<T, wchar_t> &&
                                 !std::is_same_v<T, char16_t> && !std::is_same_v<T, char32_t>,
                             int> = 0>
  LogField(const char* key, T value)
      : LogField(key,
                 std::is_signed_v<T> ? std::to_string(static_cast<long long>(value))
                                     : std::to_string(static_cast<unsigned long long>(value)),
                 RawJson{}) {}

  // `"key":value` as it goes into the line.
  const std::string& json() const { return json_; }

 private:
  struct RawJson {};
  LogField(const char* key, const std::string& raw_json, RawJson);

  std::string json_;
};

// Typed fields, in order. The line has exactly these members after `event`.
void LogEvent(const char* component, const char* level, const std::string& event,
              std::initializer_list<LogField> fields);

// `fields` is either empty or a JSON fragment of members without braces: "\"port\":80" (string
// values must go through JsonQuoted; the typed overload above does that by itself).
void LogEvent(const char* component, const char* level, const std::string& event,
              const std::string& fields = "");

// `text` as a JSON string literal: quotes and backslashes escaped, newlines as \n, the other
// control characters (< 0x20) as \u00XX; each invalid UTF-8 sequence (a stray continuation
// byte, a truncated, overlong or surrogate sequence, a code point above U+10FFFF) becomes one
// \ufffd (U+FFFD), so that the line stays valid UTF-8 and valid JSON.
std::string JsonQuoted(std::string_view text);

// Lines below `level` ("debug", "info", "warning", "error") are dropped. Default: none are.
// Unknown level names (in SetLogThreshold and LogEvent) count as "info". Thread-safe.
void SetLogThreshold(const char* level);

}  // namespace ar3l

#include "common/log.h"

#include <spdlog/logger.h>
#include <spdlog/pattern_formatter.h>
#include <spdlog/sinks/stdout_sinks.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <memory>

namespace ar3l {
namespace {

// `%*` in the pattern: the line's time (taken by spdlog when LogEvent calls it) in ms since
// the Unix epoch.
class EpochMillisFlag final : public spdlog::custom_flag_formatter {
 public:
  void format(const spdlog::details::log_msg& msg, const std::tm&,
              spdlog::memory_buf_t& dest) override {
    const long long ms =
        std::chrono::duration_cast<std::chrono::milliseconds>(msg.time.time_since_epoch()).count();
    spdlog::details::fmt_helper::append_int(ms, dest);
  }
  std::unique_ptr<custom_flag_formatter> clone() const override {
    return std::make_unique<EpochMillisFlag>();
  }
};

// The one logger: stderr, each line formatted into one buffer, then one fwrite and fflush
// under the sink's mutex. Never destroyed, so that threads still running while the process
// exits (and static destructors) can log.
spdlog::logger& Logger() {
  static spdlog::logger* const logger = [] {
    auto* created = new spdlog::logger("ar3l", std::make_shared<spdlog::sinks::stderr_sink_mt>());
    auto formatter = std::make_unique<spdlog::pattern_formatter>();
    // The message (%v) is `"level":...,"component":...,"event":...[,fields]`.
    formatter->add_flag<EpochMillisFlag>('*').set_pattern("{\"ts_ms\":%*,%v}");
    created->set_formatter(std::move(formatter));
    created->set_level(spdlog::level::trace);  // SetLogThreshold raises it
    return created;
  }();
  return *logger;
}

spdlog::level::level_enum LevelOf(std::string_view level) {
  if (level == "trace") return spdlog::level::trace;
  if (level == "debug") return spdlog::level::debug;
  if (level == "warning" || level == "warn") return spdlog::level::warn;
  if (level == "error") return spdlog::level::err;
  if (level == "critical" || level == "fatal") return spdlog::level::critical;
  return spdlog::level::info;
}

// Length of the valid UTF-8 sequence at the start of `s` (1..4), or 0 when it is invalid; then
// `*invalid` is the length of its maximal invalid subpart (1..3), replaced by one U+FFFD.
size_t Utf8SequenceLength(std::string_view s, size_t* invalid) {
  const auto byte = [&](size_t i) { return static_cast<unsigned char>(s[i]); };
  const unsigned char lead = byte(0);
  size_t length = 0;
  unsigned char low = 0x80, high = 0xBF;  // the valid range of the second byte
  if (lead >= 0xC2 && lead <= 0xDF) {
    length = 2;
  } else if (lead >= 0xE0 && lead <= 0xEF) {
    length = 3;
    if (lead == 0xE0) low = 0xA0;   // overlong
    if (lead == 0xED) high = 0x9F;  // UTF-16 surrogates
  } else if (lead >= 0xF0 && lead <= 0xF4) {
    length = 4;
    if (lead == 0xF0) low = 0x90;   // overlong
    if (lead == 0xF4) high = 0x8F;  // above U+10FFFF
  } else {
    *invalid = 1;  // a continuation byte, C0, C1 or F5..FF
    return 0;
  }
  for (size_t i = 1; i < length; ++i) {
    const unsigned char lo = i == 1 ? low : 0x80, hi = i == 1 ? high : 0xBF;
    if (i >= s.size() || byte(i) < lo || byte(i) > hi) {
      *invalid = i;
      return 0;
    }
  }
  return length;
}

}  // namespace

std::string JsonQuoted(std::string_view text) {
  std::string out = "\"";
  out.reserve(text.size() + 2);
  size_t i = 0;
  while (i < text.size()) {
    const char c = text[i];
    const unsigned char u = static_cast<unsigned char>(c);
    if (u >= 0x80) {
      size_t invalid = 0;
      const size_t length = Utf8SequenceLength(text.substr(i), &invalid);
      if (length == 0) {
        out += "\\ufffd";
        i += invalid;
      } else {
        out.append(text.data() + i, length);
        i += length;
      }
      continue;
    }
    if (c == '"' || c == '\\') {
      out += '\\';
      out += c;
    } else if (c == '\n') {
      out += "\\n";
    } else if (u < 0x20) {
      char escaped[8];
      std::snprintf(escaped, sizeof(escaped), "\\u%04x", u);
      out += escaped;
    } else {
      out += c;
    }
    ++i;
  }
  return out + "\"";
}

LogField::LogField(const char* key, const std::string& raw_json, RawJson)
    : json_(JsonQuoted(key == nullptr ? "" : key) + ":" + raw_json) {}

LogField::LogField(const char* key, const char* value)
    : LogField(key, value == nullptr ? std::string("null") : JsonQuoted(value), RawJson{}) {}

LogField::LogField(const char* key, std::string_view value)
    : LogField(key, JsonQuoted(value), RawJson{}) {}

LogField::LogField(const char* key, bool value)
    : LogField(key, value ? std::string("true") : std::string("false"), RawJson{}) {}

LogField::LogField(const char* key, double value)
    : LogField(key, std::isfinite(value) ? fmt::format("{}", value) : std::string("null"),
               RawJson{}) {}

void LogEvent(const char* component, const char* level, const std::string& event,
              const std::string& fields) {
  const char* const level_name = level == nullptr ? "info" : level;
  std::string line = "\"level\":";
  line += JsonQuoted(level_name);
  line += ",\"component\":";
  line += JsonQuoted(component == nullptr ? "" : component);
  line += ",\"event\":";
  line += JsonQuoted(event);
  if (!fields.empty()) {
    line += ',';
    line += fields;
  }
  // The string_view overload: the text is not a format string ('{' stays as it is).
  Logger().log(LevelOf(level_name), spdlog::string_view_t(line.data(), line.size()));
}

void LogEvent(const char* component, const char* level, const std::string& event,
              std::initializer_list<LogField> fields) {
  std::string joined;
  for (const LogField& field : fields) {
    if (!joined.empty()) joined += ',';
    joined += field.json();
  }
  LogEvent(component, level, event, joined);
}

void SetLogThreshold(const char* level) {
  Logger().set_level(LevelOf(level == nullptr ? "info" : level));
}

}  // namespace ar3l

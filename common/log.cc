#include "common/log.h"

#include <chrono>
#include <cstdio>

namespace ar3l {

std::string JsonQuoted(const std::string& text) {
  std::string out = "\"";
  for (char c : text) {
    const unsigned char u = static_cast<unsigned char>(c);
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
  }
  return out + "\"";
}

void LogEvent(const char* component, const char* level, const std::string& event,
              const std::string& fields) {
  const long long now_ms = std::chrono::duration_cast<std::chrono::milliseconds>(
                               std::chrono::system_clock::now().time_since_epoch())
                               .count();
  // One fprintf per line so that lines from several threads do not interleave.
  std::fprintf(stderr, "{\"ts_ms\":%lld,\"level\":\"%s\",\"component\":\"%s\",\"event\":%s%s%s}\n",
               now_ms, level, component, JsonQuoted(event).c_str(), fields.empty() ? "" : ",",
               fields.c_str());
}

}  // namespace ar3l

// Structured logs: one JSON object per line on stderr, e.g.
//   {"ts_ms":1765540000000,"level":"info","component":"labeler","event":"serving","port":50061}
// Never pass secrets (API keys, tokens) in the fields.
#pragma once

#include <string>

namespace ar3l {

// `fields` is either empty or a JSON fragment of members without braces: "\"port\":80".
void LogEvent(const char* component, const char* level, const std::string& event,
              const std::string& fields = "");

// `text` as a JSON string literal (quotes, backslashes and control characters escaped).
std::string JsonQuoted(const std::string& text);

}  // namespace ar3l

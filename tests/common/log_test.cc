// common/log.h: the exact JSON lines of both LogEvent overloads, JsonQuoted's escaping
// (quotes, backslashes, control characters, invalid UTF-8), the level threshold, and whole
// lines from several threads.
#include "common/log.h"

#include <gtest/gtest.h>

#include <chrono>
#include <climits>
#include <cmath>
#include <cstdint>
#include <regex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

namespace ar3l {
namespace {

using testing::internal::CaptureStderr;
using testing::internal::GetCapturedStderr;

long long NowMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

// The lines written by `body`, each with its ts_ms checked (within the call) and replaced by 0.
template <typename Body>
std::vector<std::string> Lines(Body body) {
  const long long before = NowMs();
  CaptureStderr();
  body();
  const std::string text = GetCapturedStderr();
  const long long after = NowMs();
  std::vector<std::string> lines;
  std::istringstream in(text);
  std::string line;
  const std::regex ts("^\\{\"ts_ms\":([0-9]+),");
  while (std::getline(in, line)) {
    std::smatch match;
    EXPECT_TRUE(std::regex_search(line, match, ts)) << line;
    if (!match.empty()) {
      const long long ms = std::stoll(match[1].str());
      EXPECT_GE(ms, before) << line;
      EXPECT_LE(ms, after) << line;
      line = "{\"ts_ms\":0," + line.substr(match[0].length());
    }
    lines.push_back(line);
  }
  EXPECT_TRUE(text.empty() || text.back() == '\n') << text;
  return lines;
}

TEST(LogEventTest, StringFieldsAsTodayExactly) {
  const auto lines = Lines([] {
    LogEvent("labeler", "info", "serving", "\"port\":50061");
    LogEvent("reward-server", "warning", "stopped");
    LogEvent("labeler", "error", "database", "\"error\":" + JsonQuoted("locked \"by\" 42"));
  });
  ASSERT_EQ(lines.size(), 3u);
  EXPECT_EQ(lines[0],
            R"({"ts_ms":0,"level":"info","component":"labeler","event":"serving","port":50061})");
  EXPECT_EQ(lines[1],
            R"({"ts_ms":0,"level":"warning","component":"reward-server","event":"stopped"})");
  EXPECT_EQ(
      lines[2],
      R"({"ts_ms":0,"level":"error","component":"labeler","event":"database","error":"locked \"by\" 42"})");
}

TEST(LogEventTest, TypedFieldsQuoteStringsAndKeepNumbers) {
  const std::string id = "s\"1\\";
  const std::string message = "line1\nline2\t{}";
  const auto lines = Lines([&] {
    LogEvent("labeler", "info", "serving", {{"port", 50061}});
    LogEvent("reward-server", "warning", "lease_failed",
             {{"session", id},
              {"error", message},
              {"literal", "a{0}b"},
              {"view", std::string_view("v")},
              {"count", static_cast<uint64_t>(UINT64_MAX)},
              {"delta", static_cast<int64_t>(LLONG_MIN)},
              {"small", static_cast<short>(-3)},
              {"ratio", 0.25},
              {"whole", 2.0},
              {"nan", std::nan("")},
              {"ok", true},
              {"none", static_cast<const char*>(nullptr)}});
    LogEvent("labeler", "info", "empty", {});
  });
  ASSERT_EQ(lines.size(), 3u);
  EXPECT_EQ(lines[0],
            R"({"ts_ms":0,"level":"info","component":"labeler","event":"serving","port":50061})");
  EXPECT_EQ(lines[1],
            R"({"ts_ms":0,"level":"warning","component":"reward-server","event":"lease_failed",)"
            R"("session":"s\"1\\","error":"line1\nline2\u0009{}","literal":"a{0}b","view":"v",)"
            R"("count":18446744073709551615,"delta":-9223372036854775808,"small":-3,)"
            R"("ratio":0.25,"whole":2,"nan":null,"ok":true,"none":null})");
  EXPECT_EQ(lines[2], R"({"ts_ms":0,"level":"info","component":"labeler","event":"empty"})");
}

TEST(LogEventTest, BothOverloadsGiveTheSameLine) {
  const std::string error = "bad \"x\"\n";
  const auto lines = Lines([&] {
    LogEvent("labeler", "warning", "ingest_failed",
             "\"server\":" + JsonQuoted("h:1") + ",\"count\":3,\"error\":" + JsonQuoted(error));
    LogEvent("labeler", "warning", "ingest_failed",
             {{"server", "h:1"}, {"count", 3}, {"error", error}});
  });
  ASSERT_EQ(lines.size(), 2u);
  EXPECT_EQ(lines[0], lines[1]);
}

TEST(LogEventTest, EventIsEscaped) {
  const auto lines = Lines([] { LogEvent("c", "info", "a\"b"); });
  ASSERT_EQ(lines.size(), 1u);
  EXPECT_EQ(lines[0], R"({"ts_ms":0,"level":"info","component":"c","event":"a\"b"})");
}

TEST(JsonQuotedTest, QuotesAndBackslashes) {
  EXPECT_EQ(JsonQuoted(""), R"("")");
  EXPECT_EQ(JsonQuoted("plain text"), R"("plain text")");
  EXPECT_EQ(JsonQuoted("say \"hi\""), R"("say \"hi\"")");
  EXPECT_EQ(JsonQuoted("C:\\dir\\"), R"("C:\\dir\\")");
  EXPECT_EQ(JsonQuoted("/{}%s"), R"("/{}%s")");
}

TEST(JsonQuotedTest, ControlCharacters) {
  EXPECT_EQ(JsonQuoted("a\nb"), R"("a\nb")");
  EXPECT_EQ(JsonQuoted("\t\r\b\f"), R"("\u0009\u000d\u0008\u000c")");
  EXPECT_EQ(JsonQuoted(std::string("\0\x01\x1f", 3)), R"("\u0000\u0001\u001f")");
  EXPECT_EQ(JsonQuoted("\x7f"), "\"\x7f\"");  // DEL is allowed in JSON strings
}

TEST(JsonQuotedTest, ValidUtf8IsKept) {
  const std::string text = "\xc3\xa9\xe2\x82\xac\xf0\x9f\x98\x80\xef\xbf\xbd\xf4\x8f\xbf\xbf";
  EXPECT_EQ(JsonQuoted(text), "\"" + text + "\"");
}

TEST(JsonQuotedTest, InvalidUtf8BecomesReplacementCharacters) {
  const std::string r = "\\ufffd";
  EXPECT_EQ(JsonQuoted("a\x80z"), "\"a" + r + "z\"");                      // lone continuation
  EXPECT_EQ(JsonQuoted("\xff\xfe"), "\"" + r + r + "\"");                  // never valid
  EXPECT_EQ(JsonQuoted("\xc0\xaf"), "\"" + r + r + "\"");                  // overlong '/'
  EXPECT_EQ(JsonQuoted("\xe0\x80\xaf"), "\"" + r + r + r + "\"");          // overlong, 3 bytes
  EXPECT_EQ(JsonQuoted("\xed\xa0\x80"), "\"" + r + r + r + "\"");          // surrogate U+D800
  EXPECT_EQ(JsonQuoted("\xf4\x90\x80\x80"), "\"" + r + r + r + r + "\"");  // > U+10FFFF
  EXPECT_EQ(JsonQuoted("\xe2\x82"), "\"" + r + "\"");                      // truncated at the end
  EXPECT_EQ(JsonQuoted("\xe2\x82z"), "\"" + r + "z\"");                    // truncated before ASCII
  EXPECT_EQ(JsonQuoted("\xf0\x9f\x98\""), "\"" + r + "\\\"\"");            // truncated before quote
  EXPECT_EQ(JsonQuoted("\xc3\xa9\xc3"), "\"\xc3\xa9" + r + "\"");          // valid, then truncated
}

TEST(LogThresholdTest, DropsLinesBelowTheThreshold) {
  const auto lines = Lines([] {
    SetLogThreshold("warning");
    LogEvent("c", "debug", "d");
    LogEvent("c", "info", "i");
    LogEvent("c", "warning", "w");
    LogEvent("c", "error", "e", {{"n", 1}});
    SetLogThreshold("trace");
    LogEvent("c", "debug", "d2");
  });
  ASSERT_EQ(lines.size(), 3u);
  EXPECT_EQ(lines[0], R"({"ts_ms":0,"level":"warning","component":"c","event":"w"})");
  EXPECT_EQ(lines[1], R"({"ts_ms":0,"level":"error","component":"c","event":"e","n":1})");
  EXPECT_EQ(lines[2], R"({"ts_ms":0,"level":"debug","component":"c","event":"d2"})");
}

TEST(LogEventTest, LinesOfSeveralThreadsStayWhole) {
  constexpr int kThreads = 4, kLines = 200;
  const std::string payload(300, 'x');
  const auto lines = Lines([&] {
    std::vector<std::thread> threads;
    for (int t = 0; t < kThreads; ++t) {
      threads.emplace_back([&, t] {
        for (int i = 0; i < kLines; ++i) {
          LogEvent("c", "info", "tick", {{"thread", t}, {"i", i}, {"payload", payload}});
        }
      });
    }
    for (auto& thread : threads) thread.join();
  });
  ASSERT_EQ(lines.size(), static_cast<size_t>(kThreads * kLines));
  const std::regex whole(
      R"(^\{"ts_ms":0,"level":"info","component":"c","event":"tick","thread":[0-3],"i":[0-9]+,"payload":"x{300}"\}$)");
  for (const auto& line : lines) EXPECT_TRUE(std::regex_match(line, whole)) << line;
}

}  // namespace
}  // namespace ar3l

// Scripted teacher, wire formats (request shapes, replies, errors, retry hints), limits and
// codecs: everything of the labeler core that needs no server.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>
#include <random>
#include <regex>
#include <thread>

#include "common/codec.h"
#include "services/labeler/core/cli_options.h"
#include "services/labeler/core/limits.h"
#include "services/labeler/core/scripted_teacher.h"
#include "services/labeler/core/vlm_wire.h"

namespace ar3l::labeler {
namespace {

using nlohmann::json;
using std::chrono::milliseconds;

TEST(CodecTest, Base64AndSha256KnownVectors) {
  EXPECT_EQ(Base64Encode(""), "");
  EXPECT_EQ(Base64Encode("f"), "Zg==");
  EXPECT_EQ(Base64Encode("fo"), "Zm8=");
  EXPECT_EQ(Base64Encode("foobar"), "Zm9vYmFy");
  EXPECT_EQ(*Base64Decode("Zm9vYmE="), "fooba");
  EXPECT_FALSE(Base64Decode("Zm9v!").ok());
  EXPECT_FALSE(Base64Decode("Zm9=v").ok());
  std::string bytes;
  for (int i = 0; i < 256; ++i) bytes += static_cast<char>(i);
  EXPECT_EQ(*Base64Decode(Base64Encode(bytes)), bytes);
  EXPECT_EQ(Sha256Hex("abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
}

TEST(ScriptedTeacherTest, RationalTeacherFollowsGroundTruth) {
  ScriptedTeacher teacher({});
  EXPECT_EQ(*teacher.Label(1.0, 2.0)->label, 1);
  EXPECT_EQ(*teacher.Label(2.0, 1.0)->label, 0);
  EXPECT_EQ(*teacher.Label(1.0, 1.0)->label, 0);  // B-Pref: a tie is "not better"
  auto missing = teacher.Label(std::nullopt, 1.0);
  ASSERT_FALSE(missing.ok());
  EXPECT_EQ(missing.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_FALSE(teacher.Label(1.0, std::nan("")).ok());
}

TEST(ScriptedTeacherTest, CyclicGroundTruthIsRingWorldsRule) {
  ScriptedTeacherOptions options;
  options.cyclic_period = 12;
  ScriptedTeacher teacher(options);
  EXPECT_EQ(*teacher.Label(3, 4)->label, 1);   // one step clockwise
  EXPECT_EQ(*teacher.Label(11, 0)->label, 1);  // across the wrap
  EXPECT_EQ(*teacher.Label(4, 3)->label, 0);
  EXPECT_EQ(*teacher.Label(0, 6)->label, 0);  // exactly half a turn is not "ahead"
  EXPECT_EQ(*teacher.Label(0, 5)->label, 1);
  EXPECT_EQ(*teacher.Label(0, 7)->label, 0);
}

TEST(ScriptedTeacherTest, NoiseOptions) {
  ScriptedTeacherOptions equal;
  equal.equal_margin = 0.5;
  EXPECT_EQ(*ScriptedTeacher(equal).Label(1.0, 1.2)->label, -1);
  EXPECT_EQ(*ScriptedTeacher(equal).Label(1.0, 2.0)->label, 1);

  ScriptedTeacherOptions skip;
  skip.skip_below = 0.0;
  auto skipped = ScriptedTeacher(skip).Label(-1.0, -2.0);
  ASSERT_TRUE(skipped.ok());
  EXPECT_FALSE(skipped->label.has_value());
  EXPECT_FALSE(skipped->skip_reason.empty());

  ScriptedTeacherOptions mistake;
  mistake.mistake = 1.0;
  EXPECT_EQ(*ScriptedTeacher(mistake).Label(1.0, 2.0)->label, 0);

  // Bradley-Terry with beta: P(second) = sigmoid(beta * delta) = sigmoid(1) ~ 0.731.
  ScriptedTeacherOptions stochastic;
  stochastic.beta = 1.0;
  stochastic.seed = 7;
  ScriptedTeacher teacher(stochastic);
  int second = 0;
  const int n = 4000;
  for (int i = 0; i < n; ++i) second += *teacher.Label(0.0, 1.0)->label;
  EXPECT_NEAR(second / double(n), 0.731, 0.03);

  ScriptedTeacherOptions bad;
  bad.mistake = 1.5;
  EXPECT_FALSE(ValidateScriptedTeacherOptions(bad).ok());
}

ChatRequest TwoTurnRequest(const VlmImage& a, const VlmImage& b) {
  ChatRequest request;
  request.model = "m-1";
  request.first = &a;
  request.second = &b;
  request.max_output_tokens = 64;
  request.turns = {{false, "question one"}, {true, "answer one"}, {false, "question two"}};
  return request;
}

TEST(WireFormatTest, GeminiRequestShape) {
  const VlmImage a{"image/png", "AAA"}, b{"image/jpeg", "BBB"};
  auto format = MakeWireFormat("gemini");
  ASSERT_TRUE(format.ok());
  const HttpPost post = (*format)->BuildRequest(TwoTurnRequest(a, b), "http://h:1/", "KEY");
  EXPECT_EQ(post.url, "http://h:1/v1beta/models/m-1:generateContent");
  EXPECT_NE(std::find(post.headers.begin(), post.headers.end(),
                      std::pair<std::string, std::string>{"x-goog-api-key", "KEY"}),
            post.headers.end());
  const json body = json::parse(post.body);
  ASSERT_EQ(body["contents"].size(), 3u);
  const json& first = body["contents"][0];
  EXPECT_EQ(first["role"], "user");
  ASSERT_EQ(first["parts"].size(), 5u);
  EXPECT_EQ(first["parts"][0]["text"], "This is Image 1:");
  EXPECT_EQ(first["parts"][1]["inline_data"]["mime_type"], "image/png");
  EXPECT_EQ(first["parts"][1]["inline_data"]["data"], Base64Encode("AAA"));
  EXPECT_EQ(first["parts"][2]["text"], "This is Image 2:");
  EXPECT_EQ(first["parts"][3]["inline_data"]["mime_type"], "image/jpeg");
  EXPECT_EQ(first["parts"][4]["text"], "question one");
  EXPECT_EQ(body["contents"][1]["role"], "model");
  EXPECT_EQ(body["contents"][1]["parts"][0]["text"], "answer one");
  EXPECT_EQ(body["contents"][2]["parts"].size(), 1u);  // images only in the first turn
  EXPECT_EQ(body["generationConfig"]["temperature"], 0);
  EXPECT_EQ(body["generationConfig"]["maxOutputTokens"], 64);
}

TEST(WireFormatTest, OpenAiAndAnthropicRequestShapes) {
  const VlmImage a{"image/png", "AAA"}, b{"image/png", "BBB"};
  auto openai = MakeWireFormat("openai");
  const HttpPost o = (*openai)->BuildRequest(TwoTurnRequest(a, b), "http://localhost:11434/v1", "");
  EXPECT_EQ(o.url, "http://localhost:11434/v1/chat/completions");  // no doubled /v1
  for (const auto& header : o.headers)
    EXPECT_NE(header.first, "Authorization");  // no key, none sent
  const json ob = json::parse(o.body);
  EXPECT_EQ(ob["messages"][0]["content"][1]["image_url"]["url"],
            "data:image/png;base64," + Base64Encode("AAA"));
  EXPECT_EQ(ob["messages"][1]["role"], "assistant");
  EXPECT_EQ(ob["max_tokens"], 64);
  EXPECT_EQ(ob["max_completion_tokens"], 64);
  EXPECT_EQ(ob["temperature"], 0);

  auto anthropic = MakeWireFormat("anthropic");
  const HttpPost an =
      (*anthropic)->BuildRequest(TwoTurnRequest(a, b), "https://api.anthropic.com", "K");
  EXPECT_EQ(an.url, "https://api.anthropic.com/v1/messages");
  const json ab = json::parse(an.body);
  EXPECT_EQ(ab["max_tokens"], 64);
  EXPECT_EQ(ab["messages"][0]["content"][1]["type"], "image");
  EXPECT_EQ(ab["messages"][0]["content"][1]["source"]["type"], "base64");
  EXPECT_EQ(ab["messages"][0]["content"][4]["text"], "question one");
  EXPECT_FALSE(MakeWireFormat("bard").ok());
}

HttpReply Reply(long status, const std::string& body,
                std::vector<std::pair<std::string, std::string>> headers = {}) {
  HttpReply reply;
  reply.status = status;
  reply.body = body;
  reply.headers = std::move(headers);
  return reply;
}

TEST(WireFormatTest, GeminiRepliesAndErrors) {
  auto format = MakeWireFormat("gemini").value();
  ChatReply ok =
      format->ParseReply(Reply(200, R"({"candidates":[{"content":{"parts":[{"text":"2"}]},
      "finishReason":"STOP"}],"usageMetadata":{"promptTokenCount":530,"candidatesTokenCount":1}})"));
  EXPECT_EQ(ok.failure, Failure::kNone);
  EXPECT_EQ(ok.text, "2");
  EXPECT_EQ(ok.input_tokens, 530u);
  EXPECT_EQ(ok.output_tokens, 1u);

  ChatReply blocked =
      format->ParseReply(Reply(200, R"({"promptFeedback":{"blockReason":"SAFETY"}})"));
  EXPECT_TRUE(blocked.blocked);
  EXPECT_EQ(blocked.block_reason, "SAFETY");

  ChatReply limited = format->ParseReply(Reply(429, R"({"error":{"code":429,"message":"slow down",
      "status":"RESOURCE_EXHAUSTED","details":[{"@type":"type.googleapis.com/google.rpc.RetryInfo",
      "retryDelay":"45.837906927s"}]}})"));
  EXPECT_EQ(limited.failure, Failure::kRetryable);
  EXPECT_TRUE(limited.rate_limited);
  ASSERT_TRUE(limited.retry_after.has_value());
  EXPECT_EQ(limited.retry_after->count(), 45838);

  ChatReply daily = format->ParseReply(Reply(429, R"({"error":{"code":429,"message":"quota",
      "status":"RESOURCE_EXHAUSTED","details":[{"@type":"type.googleapis.com/google.rpc.QuotaFailure",
      "violations":[{"quotaId":"GenerateRequestsPerDayPerProjectPerModel-FreeTier"}]}]}})"));
  EXPECT_EQ(daily.failure, Failure::kBackendPaused);
  EXPECT_EQ(daily.failure_code, StatusCode::kResourceExhausted);

  ChatReply bad_key =
      format->ParseReply(Reply(400, R"({"error":{"code":400,"message":"API key not valid"}})"));
  EXPECT_EQ(bad_key.failure, Failure::kQueryFailed);
  EXPECT_EQ(format->ParseReply(Reply(401, "{}")).failure, Failure::kBackendPaused);
  EXPECT_EQ(format->ParseReply(Reply(503, "overloaded")).failure, Failure::kRetryable);
  EXPECT_EQ(format->ParseReply(Reply(200, R"({"candidates":[{"content":)")).failure,
            Failure::kRetryable);
}

TEST(WireFormatTest, OpenAiAndAnthropicErrors) {
  auto openai = MakeWireFormat("openai").value();
  ChatReply quota =
      openai->ParseReply(Reply(429, R"({"error":{"message":"You exceeded your current quota",
      "type":"insufficient_quota","param":null,"code":"insufficient_quota"}})"));
  EXPECT_EQ(quota.failure, Failure::kBackendPaused);
  ChatReply limited = openai->ParseReply(
      Reply(429, R"({"error":{"message":"Rate limit","code":"rate_limit_exceeded"}})",
            {{"retry-after-ms", "1500"}, {"retry-after", "2"}}));
  EXPECT_EQ(limited.failure, Failure::kRetryable);
  EXPECT_EQ(limited.retry_after->count(), 1500);  // retry-after-ms wins
  ChatReply refusal = openai->ParseReply(Reply(200, R"({"choices":[{"message":{"content":null,
      "refusal":"I can't help with that."},"finish_reason":"content_filter"}]})"));
  EXPECT_TRUE(refusal.blocked);
  ChatReply answer = openai->ParseReply(Reply(200, R"({"choices":[{"message":{"content":"1"},
      "finish_reason":"stop"}],"usage":{"prompt_tokens":10,"completion_tokens":1}})"));
  EXPECT_EQ(answer.text, "1");
  EXPECT_EQ(answer.input_tokens, 10u);

  auto anthropic = MakeWireFormat("anthropic").value();
  ChatReply overloaded = anthropic->ParseReply(
      Reply(529, R"({"type":"error","error":{"type":"overloaded_error","message":"Overloaded"}})",
            {{"retry-after", "3"}}));
  EXPECT_EQ(overloaded.failure, Failure::kRetryable);
  EXPECT_EQ(overloaded.retry_after->count(), 3000);
  ChatReply credit = anthropic->ParseReply(Reply(400, R"({"type":"error","error":{"type":
      "invalid_request_error","message":"Your credit balance is too low to access the Anthropic API."}})"));
  EXPECT_EQ(credit.failure, Failure::kBackendPaused);
  ChatReply text = anthropic->ParseReply(Reply(200, R"({"content":[{"type":"text","text":"2"}],
      "stop_reason":"end_turn","usage":{"input_tokens":7,"output_tokens":1}})"));
  EXPECT_EQ(text.text, "2");
  EXPECT_EQ(text.output_tokens, 1u);
}

TEST(WireFormatTest, RedactsKeysAndParsesHints) {
  EXPECT_EQ(wire::RedactSecrets("Incorrect API key provided: sk-abc123456789xyz."),
            "Incorrect API key provided: [redacted].");
  EXPECT_EQ(wire::RedactSecrets("key AIzaSyA1234567890abcdef is bad"), "key [redacted] is bad");
  EXPECT_EQ(wire::RedactSecrets("token my-secret-token here", "my-secret-token"),
            "token [redacted] here");
  EXPECT_EQ(wire::ParseDurationString("48s")->count(), 48000);
  EXPECT_FALSE(wire::ParseDurationString("48").has_value());
  EXPECT_FALSE(wire::ParseDurationString("-1s").has_value());
}

// The old std::regex implementation recursed once per matched character and overflowed the
// stack on a ~30,000-character key-like provider message.
TEST(WireFormatTest, RedactsMegabyteKeyLikeStringsWithoutCrashing) {
  const std::string sk = "sk-" + std::string(1 << 20, 'a');
  EXPECT_EQ(wire::RedactSecrets(sk), "[redacted]");
  EXPECT_EQ(wire::RedactSecrets("error: " + sk + " end"), "error: [redacted] end");
  const std::string aiza = "AIza" + std::string(1 << 20, 'Z');
  EXPECT_EQ(wire::RedactSecrets("key " + aiza + "."), "key [redacted].");
  // Many short key-like pieces and many copies of the exact key stay linear too.
  std::string pieces;
  for (int i = 0; i < 100'000; ++i) pieces += "sk-abcdef ";
  std::string expected;
  for (int i = 0; i < 100'000; ++i) expected += "[redacted] ";
  EXPECT_EQ(wire::RedactSecrets(pieces), expected);
  std::string keys;
  for (int i = 0; i < 100'000; ++i) keys += "my-key!";
  EXPECT_EQ(wire::RedactSecrets(keys, "my-key").size(),
            100'000 * std::string("[redacted]!").size());
}

TEST(WireFormatTest, RedactionMatchesTheRegexItReplaced) {
  EXPECT_EQ(wire::RedactSecrets("sk-abcde"), "sk-abcde");  // 5 characters: too short for a key
  EXPECT_EQ(wire::RedactSecrets("sk-abcdef"), "[redacted]");
  EXPECT_EQ(wire::RedactSecrets("AIza123456789"), "AIza123456789");  // 9
  EXPECT_EQ(wire::RedactSecrets("AIza1234567890"), "[redacted]");    // 10
  EXPECT_EQ(wire::RedactSecrets("sk-ant-api03-Ab_c*d-e!"), "[redacted]!");
  EXPECT_EQ(wire::RedactSecrets("AIzaSyA12345678*9"), "[redacted]*9");  // no '*' in Google keys
  EXPECT_EQ(wire::RedactSecrets("xsk-abcdefAIzaQQ"), "x[redacted]");
  EXPECT_EQ(wire::RedactSecrets("sk-12 ssk-123456"), "sk-12 s[redacted]");
  EXPECT_EQ(wire::RedactSecrets(""), "");
  // Differential check against the old pattern on short random strings (the regex is safe there).
  const std::regex old(R"((sk-[A-Za-z0-9_\-\*]{6,})|(AIza[0-9A-Za-z_\-]{10,}))");
  const std::string alphabet = "skAIza-_*1 .x";
  std::mt19937 rng(7);
  for (int i = 0; i < 20'000; ++i) {
    std::string text(rng() % 40, ' ');
    for (char& c : text) c = alphabet[rng() % alphabet.size()];
    if (i % 3 == 0) text.insert(rng() % (text.size() + 1), "sk-");
    if (i % 5 == 0) text.insert(rng() % (text.size() + 1), "AIza");
    ASSERT_EQ(wire::RedactSecrets(text), std::regex_replace(text, old, "[redacted]")) << text;
  }
}

// 1,000,000 levels in 2 MB: nlohmann parses it iteratively, but copying a sub-object recursed
// once per level and overflowed the stack.
std::string Nested(size_t depth) { return std::string(depth, '[') + std::string(depth, ']'); }

TEST(WireFormatTest, DeeplyNestedRepliesFailCleanly) {
  const std::string deep = Nested(1'000'000);
  struct Case {
    const char* backend;
    long status;
    std::string body;
  };
  const std::vector<Case> cases = {
      {"openai", 200, R"({"choices":[{"message":)" + deep + "}]}"},
      {"openai", 200, R"({"choices":[{"message":{"content":)" + deep + "}}]}"},
      {"openai", 429, R"({"error":)" + deep + "}"},
      {"gemini", 200, R"({"candidates":[{"content":{"parts":)" + deep + "}}]}"},
      {"gemini", 429, R"({"error":{"message":"slow","details":)" + deep + "}}"},
      {"anthropic", 200, R"({"content":)" + deep + "}"},
      {"anthropic", 529, R"({"type":"error","error":)" + deep + "}"},
      // Stray closers first must not hide the depth that follows.
      {"openai", 200, "]]]]" + deep},
  };
  for (const Case& c : cases) {
    auto format = MakeWireFormat(c.backend).value();
    const ChatReply reply = format->ParseReply(Reply(c.status, c.body));
    EXPECT_NE(reply.failure, Failure::kNone) << c.backend << " " << c.status;
    EXPECT_NE(reply.failure_reason.find("nested deeper than"), std::string::npos)
        << c.backend << " " << c.status << ": " << reply.failure_reason;
    if (c.status == 200) {
      EXPECT_EQ(reply.failure, Failure::kRetryable) << c.backend;
    } else {
      EXPECT_EQ(reply.failure_reason.rfind("HTTP " + std::to_string(c.status), 0), 0u)
          << reply.failure_reason;
    }
  }
  // Real replies are shallow; a bracket-heavy answer string is not nesting.
  auto openai = MakeWireFormat("openai").value();
  const ChatReply fine =
      openai->ParseReply(Reply(200, R"({"choices":[{"message":{"content":")" + Nested(10'000) +
                                        R"("}}],"x":)" + Nested(40) + "}"));
  EXPECT_EQ(fine.failure, Failure::kNone) << fine.failure_reason;
  EXPECT_EQ(fine.text, Nested(10'000));
  const ChatReply escaped =
      openai->ParseReply(Reply(200, R"({"choices":[{"message":{"content":"\"[[[\\"}}]})"));
  EXPECT_EQ(escaped.failure, Failure::kNone) << escaped.failure_reason;
  EXPECT_EQ(escaped.text, "\"[[[\\");
}

// Hints are parsed as doubles; converting 1e300 s to int64 ms was undefined (INT64_MIN in
// practice), which slipped under max_server_hint and retried at once.
TEST(WireFormatTest, HugeOrInvalidRetryHintsAreSafe) {
  const milliseconds longest_limit(3'600'000);  // the largest --max-retry-hint-ms
  const std::string huge_integer = "9" + std::string(40, '0');
  for (const std::string& value : {std::string("1e300"), huge_integer, std::string("1e16")}) {
    const auto duration = wire::ParseDurationString(value + "s");
    ASSERT_TRUE(duration.has_value()) << value;
    EXPECT_GT(*duration, longest_limit) << value;
    for (const char* header : {"retry-after-ms", "retry-after"}) {
      const auto hint = wire::RetryAfterFromHeaders(Reply(429, "", {{header, value}}));
      ASSERT_TRUE(hint.has_value()) << header << " " << value;
      EXPECT_GT(*hint, longest_limit) << header << " " << value;
    }
  }
  for (const std::string value : {"inf", "-inf", "nan", "-5", "", "abc", "5x"}) {
    EXPECT_FALSE(wire::ParseDurationString(value + "s").has_value()) << value;
    for (const char* header : {"retry-after-ms", "retry-after"}) {
      EXPECT_FALSE(wire::RetryAfterFromHeaders(Reply(429, "", {{header, value}})).has_value())
          << header << " " << value;
    }
  }
  // Ordinary hints are unchanged.
  EXPECT_EQ(wire::ParseDurationString("45.8s")->count(), 45800);
  EXPECT_EQ(wire::RetryAfterFromHeaders(Reply(429, "", {{"retry-after-ms", "20.5"}}))->count(), 21);
  EXPECT_EQ(wire::RetryAfterFromHeaders(Reply(429, "", {{"retry-after", "3"}}))->count(), 3000);
  // Gemini's RetryInfo goes through the same parser.
  auto gemini = MakeWireFormat("gemini").value();
  ChatReply limited = gemini->ParseReply(Reply(429, R"({"error":{"code":429,"message":"slow",
      "details":[{"@type":"type.googleapis.com/google.rpc.RetryInfo","retryDelay":"1e300s"}]}})"));
  ASSERT_TRUE(limited.retry_after.has_value());
  EXPECT_GT(*limited.retry_after, longest_limit);
}

TEST(CliOptionsTest, MaxResponseBytesIsABackendFlag) {
  std::vector<Flag> rest;
  auto defaults = ParseCommonOptions({}, &rest);
  ASSERT_TRUE(defaults.ok()) << defaults.status().ToString();
  EXPECT_EQ(defaults->backends.at(0).http.max_response_bytes, size_t(16) << 20);
  auto set = ParseCommonOptions({{"backend", "openai"},
                                 {"model", "m"},
                                 {"base-url", "http://127.0.0.1:1"},
                                 {"max-response-bytes", "1048576"}},
                                &rest);
  ASSERT_TRUE(set.ok()) << set.status().ToString();
  EXPECT_EQ(set->backends.at(0).http.max_response_bytes, size_t(1) << 20);
  for (const char* bad : {"0", "-1", "lots", "1e9"}) {
    auto rejected = ParseCommonOptions({{"max-response-bytes", bad}}, &rest);
    ASSERT_FALSE(rejected.ok()) << bad;
    EXPECT_NE(rejected.status().message().find("--max-response-bytes"), std::string::npos);
  }
  EXPECT_NE(CommonOptionsHelp().find("--max-response-bytes N"), std::string::npos);
}

TEST(LimitsTest, BackoffIsCappedAndJittered) {
  RetryPolicy policy;
  std::mt19937_64 rng(1);
  for (int attempt = 1; attempt < 12; ++attempt) {
    const int64_t cap = std::min<int64_t>(8000, 500LL << (attempt - 1));
    for (int i = 0; i < 50; ++i) {
      const auto wait = policy.Backoff(attempt, std::nullopt, rng);
      EXPECT_GE(wait.count(), 0);
      EXPECT_LE(wait.count(), cap);
    }
  }
  EXPECT_EQ(policy.Backoff(3, milliseconds(1234), rng).count(), 1234);  // the server's hint wins
}

TEST(LimitsTest, BudgetStopsAtItsCaps) {
  Budget queries(3, 0);
  EXPECT_TRUE(queries.TryStartQuery());
  EXPECT_TRUE(queries.TryStartQuery());
  EXPECT_TRUE(queries.TryStartQuery());
  EXPECT_FALSE(queries.TryStartQuery());
  EXPECT_TRUE(queries.exhausted());
  EXPECT_NE(queries.reason().find("query budget"), std::string::npos);

  Budget tokens(0, 100);
  EXPECT_TRUE(tokens.TryStartQuery());
  tokens.AddTokens(60);
  EXPECT_TRUE(tokens.TryStartQuery());
  tokens.AddTokens(60);
  EXPECT_FALSE(tokens.TryStartQuery());
  EXPECT_NE(tokens.reason().find("token budget"), std::string::npos);
}

TEST(LimitsTest, RateLimiterSpacesRequests) {
  // 600 per minute = one per 100 ms once the initial minute's burst is used up.
  RateLimiter limiter(600, 0);
  for (int i = 0; i < 600; ++i) ASSERT_TRUE(limiter.Acquire(0, nullptr));
  const auto start = Clock::now();
  ASSERT_TRUE(limiter.Acquire(0, nullptr));
  ASSERT_TRUE(limiter.Acquire(0, nullptr));
  EXPECT_GE(Clock::now() - start, milliseconds(150));
  // A hold (the server's retry hint) delays everyone; cancellation ends the wait.
  limiter.HoldUntil(Clock::now() + std::chrono::seconds(30));
  std::atomic<bool> cancel{false};
  std::thread stopper([&] {
    std::this_thread::sleep_for(milliseconds(100));
    cancel.store(true);
    limiter.WakeAll();
  });
  EXPECT_FALSE(limiter.Acquire(0, &cancel));
  stopper.join();
}

}  // namespace
}  // namespace ar3l::labeler

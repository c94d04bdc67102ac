// Scripted teacher, wire formats (request shapes, replies, errors, retry hints), limits and
// codecs: everything of the labeler core that needs no server.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>
#include <thread>

#include "services/common/codec.h"
#include "services/labeler/limits.h"
#include "services/labeler/scripted_teacher.h"
#include "services/labeler/vlm_wire.h"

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
  EXPECT_EQ(*teacher.Label(0, 6)->label, 0);   // exactly half a turn is not "ahead"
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
  for (const auto& header : o.headers) EXPECT_NE(header.first, "Authorization");  // no key, none sent
  const json ob = json::parse(o.body);
  EXPECT_EQ(ob["messages"][0]["content"][1]["image_url"]["url"], "data:image/png;base64," + Base64Encode("AAA"));
  EXPECT_EQ(ob["messages"][1]["role"], "assistant");
  EXPECT_EQ(ob["max_tokens"], 64);
  EXPECT_EQ(ob["max_completion_tokens"], 64);
  EXPECT_EQ(ob["temperature"], 0);

  auto anthropic = MakeWireFormat("anthropic");
  const HttpPost an = (*anthropic)->BuildRequest(TwoTurnRequest(a, b), "https://api.anthropic.com", "K");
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
  ChatReply ok = format->ParseReply(Reply(200, R"({"candidates":[{"content":{"parts":[{"text":"2"}]},
      "finishReason":"STOP"}],"usageMetadata":{"promptTokenCount":530,"candidatesTokenCount":1}})"));
  EXPECT_EQ(ok.failure, Failure::kNone);
  EXPECT_EQ(ok.text, "2");
  EXPECT_EQ(ok.input_tokens, 530u);
  EXPECT_EQ(ok.output_tokens, 1u);

  ChatReply blocked = format->ParseReply(Reply(200, R"({"promptFeedback":{"blockReason":"SAFETY"}})"));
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

  ChatReply bad_key = format->ParseReply(Reply(400, R"({"error":{"code":400,"message":"API key not valid"}})"));
  EXPECT_EQ(bad_key.failure, Failure::kQueryFailed);
  EXPECT_EQ(format->ParseReply(Reply(401, "{}")).failure, Failure::kBackendPaused);
  EXPECT_EQ(format->ParseReply(Reply(503, "overloaded")).failure, Failure::kRetryable);
  EXPECT_EQ(format->ParseReply(Reply(200, R"({"candidates":[{"content":)")).failure, Failure::kRetryable);
}

TEST(WireFormatTest, OpenAiAndAnthropicErrors) {
  auto openai = MakeWireFormat("openai").value();
  ChatReply quota = openai->ParseReply(Reply(429, R"({"error":{"message":"You exceeded your current quota",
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
  EXPECT_EQ(wire::RedactSecrets("token my-secret-token here", "my-secret-token"), "token [redacted] here");
  EXPECT_EQ(wire::ParseDurationString("48s")->count(), 48000);
  EXPECT_FALSE(wire::ParseDurationString("48").has_value());
  EXPECT_FALSE(wire::ParseDurationString("-1s").has_value());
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

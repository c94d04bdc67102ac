// The labeler core against the fake VLM over real HTTP on loopback: every provider and prompt
// style, chatty answers, 429s with each provider's retry hint, 503 bursts, billing and quota
// stops, bad keys, malformed JSON, slow answers, safety blocks, the response cache, budgets,
// image preparation, concurrency, and keys kept out of errors and the database.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <sstream>
#include <thread>

#include "common/codec.h"
#include "services/labeler/core/labeler.h"
#include "storage/database.h"
#include "tests/labeler/fake_vlm.h"

namespace ar3l::testing {
namespace {

using labeler::BackendConfig;
using labeler::Labeler;
using labeler::LabelerOptions;
using labeler::PairRequest;
using labeler::PairResult;
using nlohmann::json;

constexpr char kKey[] = "test-key-5f1e9c0a7b";

std::string Png(int value, int width = 64, int height = 48) {
  cv::Mat rgb(height, width, CV_8UC3, cv::Scalar(value, 255 - value, value / 2));
  return *EncodeRgb(rgb, ImageEncoding::kPng);
}

ImageView View(const std::string& bytes, ImageEncoding encoding = ImageEncoding::kPng) {
  ImageView view;
  view.encoding = encoding;
  view.data = reinterpret_cast<const uint8_t*>(bytes.data());
  view.size = bytes.size();
  return view;
}

class LabelerHttpTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(fake_.Start());
    dir_ = fake_.process().dir();
    first_ = Png(10);
    second_ = Png(200);
  }

  BackendConfig Backend(const std::string& kind) {
    BackendConfig config;
    config.kind = kind;
    config.model = kind == "gemini"   ? "gemini-2.0-flash"
                   : kind == "openai" ? "gpt-4.1-nano"
                                      : "claude-x";
    config.base_url = fake_.base_url();
    config.api_key = kKey;
    config.max_output_tokens = 64;
    config.retry.initial_backoff = std::chrono::milliseconds(20);
    config.retry.max_backoff = std::chrono::milliseconds(100);
    config.http.total_timeout = std::chrono::milliseconds(5000);
    return config;
  }

  std::unique_ptr<Labeler> Make(std::vector<BackendConfig> backends, LabelerOptions options = {},
                                bool cache = true) {
    if (cache && !db_) {
      auto db = storage::Database::Open(dir_ + "/labeler.db");
      EXPECT_TRUE(db.ok());
      db_ = std::move(*db);
    }
    auto labeler = Labeler::Create(options, std::move(backends), cache ? db_.get() : nullptr);
    EXPECT_TRUE(labeler.ok()) << labeler.status().ToString();
    return labeler.ok() ? std::move(*labeler) : nullptr;
  }

  PairRequest Pair(const std::string& style = "", bool bypass = false) {
    PairRequest request;
    request.goal = "balance the brown pole on the black cart to be upright";
    request.first = View(first_);
    request.second = View(second_);
    request.prompt_style = style;
    request.bypass_cache = bypass;
    return request;
  }

  FakeVlm fake_{{"--api-key", kKey}};
  std::string dir_;
  std::string first_, second_;
  std::unique_ptr<storage::Database> db_;
};

TEST_F(LabelerHttpTest, EveryProviderAndPromptStyleGivesTheFakesVerdict) {
  const std::vector<std::pair<std::string, int>> styles = {
      {"S1", 1}, {"S2", 2}, {"S2+CoT", 4}, {"S1_2", 1}, {"S2_2", 2}};
  for (const std::string kind : {"gemini", "openai", "anthropic"}) {
    auto labeler = Make({Backend(kind)}, {}, /*cache=*/false);
    for (const auto& [style, turns] : styles) {
      for (const std::string answer : {"second", "first"}) {
        fake_.Reset();
        fake_.Configure({{"unknown_answer", answer}});
        auto result = labeler->LabelPair(Pair(style));
        ASSERT_TRUE(result.ok()) << kind << " " << style << ": " << result.status().ToString();
        ASSERT_TRUE(result->label.has_value())
            << kind << " " << style << ": " << result->invalid_reason;
        EXPECT_EQ(*result->label, answer == "second" ? 1 : 0) << kind << " " << style;
        EXPECT_EQ(result->raw_answers.size(), size_t(turns)) << kind << " " << style;
        EXPECT_EQ(result->attempts, uint32_t(turns));
        EXPECT_GT(result->input_tokens, 2u * 258u);  // the fake bills 258 per image per turn
        const json stats = fake_.StatsWithLog(turns);
        ASSERT_EQ(stats["log"].size(), size_t(turns)) << kind << " " << style;
        for (size_t i = 0; i < stats["log"].size(); ++i) {
          const json& entry = stats["log"][i];
          EXPECT_EQ(entry["status"], 200) << entry.dump();
          EXPECT_EQ(entry["auth_ok"], true);
          EXPECT_EQ(entry["image_count"], 2);
          EXPECT_EQ(entry["turns"], int(2 * i + 1)) << "a real multi-turn conversation";
        }
      }
    }
  }
}

TEST_F(LabelerHttpTest, ChattyAnswersParseLikePlainOnes) {
  auto labeler = Make({Backend("gemini")}, {}, /*cache=*/false);
  for (const std::string style : {"S1", "S1_2", "S2"}) {
    for (const std::string answer : {"second", "first"}) {
      fake_.Reset();
      fake_.Configure({{"style", "chatty"}, {"unknown_answer", answer}});
      for (int variant = 0; variant < 7; ++variant) {
        auto result = labeler->LabelPair(Pair(style));
        ASSERT_TRUE(result.ok()) << result.status().ToString();
        ASSERT_TRUE(result->label.has_value())
            << style << " variant " << variant << ": \"" << result->raw_answers.back() << "\" "
            << result->invalid_reason;
        EXPECT_EQ(*result->label, answer == "second" ? 1 : 0)
            << style << ": \"" << result->raw_answers.back() << "\"";
      }
    }
  }
}

// A hint of 1e300 s arrives as a 301-digit integer (Gemini retryDelay, OpenAI retry-after-ms):
// its conversion to milliseconds used to overflow to a negative wait that passed the
// --max-retry-hint-ms check, so the labeler retried at once instead of giving up.
TEST_F(LabelerHttpTest, HugeRetryHintsGiveUpInsteadOfRetryingAtOnce) {
  for (const std::string kind : {"gemini", "openai"}) {
    auto labeler = Make({Backend(kind)}, {}, /*cache=*/false);
    fake_.Reset();
    fake_.Configure({{"rate_limit", {{"count", 2}, {"retry_after_s", 1e300}}}});
    auto result = labeler->LabelPair(Pair("S1"));
    ASSERT_FALSE(result.ok()) << kind << ": answered after retrying at once";
    EXPECT_NE(result.status().message().find("s retry limit"), std::string::npos)
        << kind << ": " << result.status().ToString();
    EXPECT_EQ(fake_.total_requests(), 1) << kind;
  }
}

TEST_F(LabelerHttpTest, RateLimitsAreRetriedAfterEachProvidersHint) {
  for (const std::string kind : {"gemini", "openai", "anthropic"}) {
    auto labeler = Make({Backend(kind)}, {}, /*cache=*/false);
    fake_.Reset();
    fake_.Configure({{"rate_limit", {{"count", 2}, {"retry_after_s", 0.3}}}});
    const auto start = std::chrono::steady_clock::now();
    auto result = labeler->LabelPair(Pair("S1"));
    const auto elapsed = std::chrono::steady_clock::now() - start;
    ASSERT_TRUE(result.ok()) << kind << ": " << result.status().ToString();
    EXPECT_TRUE(result->label.has_value());
    EXPECT_EQ(result->attempts, 3u) << kind;
    // Two waits of the server's 0.3 s hint (Anthropic's retry-after is whole seconds: 1 s).
    EXPECT_GE(elapsed, std::chrono::milliseconds(kind == "anthropic" ? 1900 : 590)) << kind;
    const auto& counters = labeler->backends().front()->counters();
    EXPECT_EQ(counters.rate_limited.load(), 2u);
    EXPECT_EQ(counters.retries.load(), 2u);
  }
}

TEST_F(LabelerHttpTest, TransientFailuresAreRetriedUpToTheCap) {
  for (const std::string kind : {"gemini", "openai", "anthropic"}) {
    auto config = Backend(kind);
    config.retry.max_attempts = 4;
    auto labeler = Make({config}, {}, /*cache=*/false);
    fake_.Reset();
    fake_.Configure({{"fail_first", 3}, {"fail_status", kind == "anthropic" ? 529 : 503}});
    auto result = labeler->LabelPair(Pair("S1"));
    ASSERT_TRUE(result.ok()) << kind << ": " << result.status().ToString();
    EXPECT_EQ(result->attempts, 4u);

    fake_.Reset();
    fake_.Configure({{"fail_first", 100}});
    auto failed = labeler->LabelPair(Pair("S1"));
    ASSERT_FALSE(failed.ok());
    EXPECT_EQ(failed.status().code(), StatusCode::kUnavailable) << failed.status().ToString();
    EXPECT_NE(failed.status().message().find("gave up after 4 attempts"), std::string::npos)
        << failed.status().message();
    EXPECT_EQ(fake_.total_requests(), 4);
    EXPECT_EQ(labeler->backends().front()->counters().failures.load(), 1u);
    EXPECT_FALSE(labeler->backends().front()->paused()) << "transient errors do not pause";
  }
}

TEST_F(LabelerHttpTest, BillingAndDailyQuotaPauseTheBackend) {
  for (const std::string kind : {"gemini", "openai", "anthropic"}) {
    auto labeler = Make({Backend(kind)}, {}, /*cache=*/false);
    fake_.Reset();
    fake_.Configure({{"insufficient_quota", true}});
    auto result = labeler->LabelPair(Pair("S1"));
    ASSERT_FALSE(result.ok());
    EXPECT_EQ(result.status().code(), StatusCode::kResourceExhausted) << result.status().ToString();
    EXPECT_EQ(fake_.total_requests(), 1) << kind << ": a billing stop is never retried";
    const labeler::Backend& backend = *labeler->backends().front();
    EXPECT_TRUE(backend.paused());
    EXPECT_FALSE(backend.pause_reason().empty());
    // Paused: the next pair fails at once without asking.
    auto next = labeler->LabelPair(Pair("S1"));
    ASSERT_FALSE(next.ok());
    EXPECT_EQ(next.status().code(), StatusCode::kFailedPrecondition);
    EXPECT_EQ(fake_.total_requests(), 1);
  }
}

TEST_F(LabelerHttpTest, AWrongKeyPausesAndIsNeverEchoed) {
  auto config = Backend("openai");
  config.api_key = "sk-wrongwrongwrong123";
  auto labeler = Make({config}, {}, /*cache=*/false);
  auto result = labeler->LabelPair(Pair("S1"));
  ASSERT_FALSE(result.ok());
  EXPECT_EQ(result.status().code(), StatusCode::kFailedPrecondition) << result.status().ToString();
  EXPECT_EQ(result.status().message().find("sk-wrongwrongwrong123"), std::string::npos);
  EXPECT_EQ(labeler->backends().front()->pause_reason().find("wrongwrong"), std::string::npos);
  EXPECT_TRUE(labeler->backends().front()->paused());
}

TEST_F(LabelerHttpTest, MalformedJsonAndSlowAnswersFailAfterRetries) {
  auto config = Backend("gemini");
  config.retry.max_attempts = 2;
  config.http.total_timeout = std::chrono::milliseconds(300);
  auto labeler = Make({config}, {}, /*cache=*/false);
  fake_.Configure({{"malformed_json", true}});
  auto malformed = labeler->LabelPair(Pair("S1"));
  ASSERT_FALSE(malformed.ok());
  EXPECT_EQ(malformed.status().code(), StatusCode::kUnavailable);
  EXPECT_NE(malformed.status().message().find("malformed"), std::string::npos);

  fake_.Reset();
  fake_.Configure({{"slow_ms", 1500}});
  const auto start = std::chrono::steady_clock::now();
  auto slow = labeler->LabelPair(Pair("S1"));
  ASSERT_FALSE(slow.ok());
  EXPECT_EQ(slow.status().code(), StatusCode::kDeadlineExceeded) << slow.status().ToString();
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::milliseconds(1400));
}

TEST_F(LabelerHttpTest, SafetyBlocksAndGarbageGiveNoLabel) {
  for (const std::string kind : {"gemini", "openai", "anthropic"}) {
    auto labeler = Make({Backend(kind)}, {}, /*cache=*/false);
    fake_.Configure({{"safety_block", true}});
    auto blocked = labeler->LabelPair(Pair("S1"));
    ASSERT_TRUE(blocked.ok()) << kind << ": " << blocked.status().ToString();
    EXPECT_FALSE(blocked->label.has_value());
    EXPECT_EQ(blocked->invalid_reason.rfind("safety block", 0), 0u) << blocked->invalid_reason;
    fake_.Configure({{"mode", "garbage"}});
    auto garbage = labeler->LabelPair(Pair("S1"));
    ASSERT_TRUE(garbage.ok());
    EXPECT_FALSE(garbage->label.has_value());
    EXPECT_NE(garbage->invalid_reason.find("unparseable"), std::string::npos);
    EXPECT_EQ(labeler->backends().front()->counters().invalid_answers.load(), 2u);
  }
}

TEST_F(LabelerHttpTest, TheCacheMakesRepeatsFreeAndSurvivesARestart) {
  {
    auto labeler = Make({Backend("gemini")});
    auto first = labeler->LabelPair(Pair("S2"));
    ASSERT_TRUE(first.ok());
    EXPECT_FALSE(first->cached);
    EXPECT_EQ(fake_.total_requests(), 2);
    auto again = labeler->LabelPair(Pair("S2"));
    ASSERT_TRUE(again.ok());
    EXPECT_TRUE(again->cached);
    EXPECT_EQ(again->label, first->label);
    EXPECT_EQ(again->raw_answers, first->raw_answers);
    EXPECT_EQ(again->input_tokens, first->input_tokens);
    EXPECT_EQ(again->latency_ms, 0u);
    EXPECT_EQ(fake_.total_requests(), 2) << "a cached pair costs nothing";
    auto other_style = labeler->LabelPair(Pair("S1"));
    EXPECT_FALSE(other_style->cached);
    auto bypass = labeler->LabelPair(Pair("S2", /*bypass=*/true));
    EXPECT_FALSE(bypass->cached);
    EXPECT_EQ(fake_.total_requests(), 5);
    EXPECT_EQ(labeler->counters().cache_hits.load(), 1u);
  }
  db_.reset();
  auto labeler = Make({Backend("gemini")});  // reopens the same database file
  auto restored = labeler->LabelPair(Pair("S2"));
  ASSERT_TRUE(restored.ok());
  EXPECT_TRUE(restored->cached);
  EXPECT_EQ(fake_.total_requests(), 5);
  // The key went into the requests' headers, never into the database.
  db_.reset();
  std::ifstream in(dir_ + "/labeler.db", std::ios::binary);
  std::stringstream bytes;
  bytes << in.rdbuf();
  EXPECT_EQ(bytes.str().find(kKey), std::string::npos);
}

TEST_F(LabelerHttpTest, BudgetCapsStopQueriesButNotCacheHits) {
  LabelerOptions options;
  options.max_queries = 2;
  auto labeler = Make({Backend("openai")}, options);
  ASSERT_TRUE(labeler->LabelPair(Pair("S1")).ok());
  ASSERT_TRUE(labeler->LabelPair(Pair("S1_2")).ok());
  auto third = labeler->LabelPair(Pair("S2"));
  ASSERT_FALSE(third.ok());
  EXPECT_EQ(third.status().code(), StatusCode::kResourceExhausted);
  EXPECT_NE(third.status().message().find("query budget"), std::string::npos);
  EXPECT_TRUE(labeler->budget().exhausted());
  EXPECT_EQ(fake_.total_requests(), 2);
  auto cached = labeler->LabelPair(Pair("S1"));
  ASSERT_TRUE(cached.ok());
  EXPECT_TRUE(cached->cached);

  LabelerOptions tokens;
  tokens.max_tokens = 600;  // one S1 query bills ~550 tokens at the fake's rates
  db_.reset();
  auto small = Make({Backend("openai")}, tokens, /*cache=*/false);
  ASSERT_TRUE(small->LabelPair(Pair("S1")).ok());
  ASSERT_TRUE(small->LabelPair(Pair("S1", true)).ok());
  auto over = small->LabelPair(Pair("S1", true));
  ASSERT_FALSE(over.ok());
  EXPECT_NE(over.status().message().find("token budget"), std::string::npos);
}

TEST_F(LabelerHttpTest, ImagesAreSentAsIsOrShrunkAndReencoded) {
  LabelerOptions options;
  options.max_image_side = 100;
  auto labeler = Make({Backend("gemini")}, options, /*cache=*/false);
  const std::string big = Png(50, 400, 300);
  cv::Mat raw_rgb(60, 80, CV_8UC3, cv::Scalar(1, 2, 3));
  std::string raw(reinterpret_cast<const char*>(raw_rgb.data), raw_rgb.total() * 3);
  PairRequest request = Pair("S1");
  request.first = View(big);
  request.second = View(raw, ImageEncoding::kRawRgb8);
  request.second.width = 80;
  request.second.height = 60;
  ASSERT_TRUE(labeler->LabelPair(request).ok());
  const json entry = fake_.StatsWithLog(1)["log"][0];
  EXPECT_EQ(entry["image_mimes"], json::array({"image/png", "image/png"}));
  EXPECT_NE(entry["image_sha256"][0], Sha256Hex(big)) << "400x300 is shrunk to 100x75";
  EXPECT_LT(entry["image_bytes"][0].get<int>(), int(big.size()));

  fake_.Reset();
  ASSERT_TRUE(labeler->LabelPair(Pair("S1")).ok());
  const json small = fake_.StatsWithLog(1)["log"][0];
  EXPECT_EQ(small["image_sha256"][0], Sha256Hex(first_)) << "a small PNG goes byte for byte";
  EXPECT_EQ(small["image_sha256"][1], Sha256Hex(second_));

  PairRequest bad = Pair("S1");
  const std::string junk = "not a png at all";
  bad.second = View(junk);
  auto rejected = labeler->LabelPair(bad);
  ASSERT_FALSE(rejected.ok());
  EXPECT_EQ(rejected.status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(rejected.status().message().rfind("second", 0), 0u) << rejected.status().message();
}

TEST_F(LabelerHttpTest, ManyPairsInFlightAtOnce) {
  fake_.Configure({{"latency_ms", 300}});
  auto labeler = Make({Backend("gemini")}, {}, /*cache=*/false);
  std::vector<std::thread> threads;
  std::atomic<int> labelled{0};
  const auto start = std::chrono::steady_clock::now();
  for (int i = 0; i < 32; ++i) {
    threads.emplace_back([&] {
      auto result = labeler->LabelPair(Pair("S1"));
      if (result.ok() && result->label) labelled.fetch_add(1);
    });
  }
  for (auto& thread : threads) thread.join();
  EXPECT_EQ(labelled.load(), 32);
  EXPECT_GE(fake_.Stats(0)["max_concurrent"].get<int>(), 24);
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::seconds(3));
}

TEST_F(LabelerHttpTest, IdenticalPairsInFlightAtOnceAreAskedOnce) {
  fake_.Configure({{"latency_ms", 300}});
  auto labeler = Make({Backend("openai")});
  std::vector<std::thread> threads;
  std::atomic<int> labelled{0}, cached{0};
  for (int i = 0; i < 8; ++i) {
    threads.emplace_back([&] {
      auto result = labeler->LabelPair(Pair("S1"));
      if (result.ok() && result->label) labelled.fetch_add(1);
      if (result.ok() && result->cached) cached.fetch_add(1);
    });
  }
  for (auto& thread : threads) thread.join();
  EXPECT_EQ(labelled.load(), 8);
  EXPECT_EQ(cached.load(), 7);
  EXPECT_EQ(fake_.total_requests(), 1);
}

TEST_F(LabelerHttpTest, TokensOfAFailedConversationCountAgainstTheBudget) {
  LabelerOptions options;
  options.max_tokens = 100000;
  auto config = Backend("gemini");
  config.retry.max_attempts = 1;
  auto labeler = Make({config}, options, /*cache=*/false);
  // S2's first turn is answered (and billed), its second fails for good.
  fake_.Configure({{"fail_every", 2}, {"fail_status", 400}});
  auto result = labeler->LabelPair(Pair("S2"));
  ASSERT_FALSE(result.ok());
  EXPECT_GT(labeler->budget().tokens(), 500u) << "the first turn's tokens were paid for";
}

// ---- the order-swapped double check ---------------------------------------------------------

// A fake VLM that knows the truth of two pairs (a pair folder indexed by file hash): `first_`,
// `second_` with label 1 (Image 2 better) and `other_first`, `other_second` with label 0.
class DoubleCheckHttpTest : public LabelerHttpTest {
 protected:
  void SetUp() override {
    LabelerHttpTest::SetUp();
    other_first_ = Png(60);
    other_second_ = Png(140);
    const std::string root = dir_ + "/pairs";
    WriteFile(root + "/task/1/00.png", first_);
    WriteFile(root + "/task/1/01.png", second_);
    WriteFile(root + "/task/0/10.png", other_first_);
    WriteFile(root + "/task/0/11.png", other_second_);
    truth_ =
        std::make_unique<FakeVlm>(std::vector<std::string>{"--api-key", kKey, "--dataset", root});
    ASSERT_TRUE(truth_->Start());
  }

  static void WriteFile(const std::string& path, const std::string& bytes) {
    std::filesystem::create_directories(std::filesystem::path(path).parent_path());
    std::ofstream(path, std::ios::binary) << bytes;
  }

  std::unique_ptr<Labeler> MakeChecked() {
    BackendConfig backend = Backend("gemini");
    backend.base_url = truth_->base_url();
    LabelerOptions options;
    options.double_check = true;
    return Make({backend}, options);
  }

  PairRequest OtherPair(const std::string& style = "") {
    PairRequest request = Pair(style);
    request.first = View(other_first_);
    request.second = View(other_second_);
    return request;
  }

  std::string other_first_, other_second_;
  std::unique_ptr<FakeVlm> truth_;
};

TEST_F(DoubleCheckHttpTest, ConsistentPairsAreLabelledWithTheSwappedAnswerMappedBack) {
  auto labeler = MakeChecked();
  auto second_better = labeler->LabelPair(Pair());
  ASSERT_TRUE(second_better.ok()) << second_better.status().ToString();
  ASSERT_TRUE(second_better->label.has_value()) << second_better->invalid_reason;
  EXPECT_EQ(*second_better->label, 1);
  EXPECT_TRUE(second_better->double_checked);
  EXPECT_FALSE(second_better->inconsistent);
  // Two conversations: as asked ("2") and swapped ("1": the same frame, now Image 1).
  ASSERT_EQ(second_better->raw_answers.size(), 2u);
  EXPECT_EQ(second_better->raw_answers[0], "[as asked: Image 1 = first, Image 2 = second]\n2");
  EXPECT_EQ(second_better->raw_answers[1], "[swapped: Image 1 = second, Image 2 = first]\n1");
  json stats = truth_->StatsWithLog(2);
  ASSERT_EQ(stats["log"].size(), 2u);
  EXPECT_EQ(stats["log"][0]["image_sha256"][0], Sha256Hex(first_));
  EXPECT_EQ(stats["log"][1]["image_sha256"][0], Sha256Hex(second_));
  EXPECT_EQ(stats["log"][1]["image_sha256"][1], Sha256Hex(first_));
  EXPECT_EQ(second_better->input_tokens, stats["log"][0]["usage"][0].get<uint32_t>() +
                                             stats["log"][1]["usage"][0].get<uint32_t>());
  EXPECT_EQ(second_better->attempts, 2u);

  // A two-turn prompt: four turns, the first one better in both orders.
  auto first_better = labeler->LabelPair(OtherPair("S2"));
  ASSERT_TRUE(first_better.ok()) << first_better.status().ToString();
  EXPECT_EQ(first_better->label, 0) << first_better->invalid_reason;
  EXPECT_EQ(first_better->raw_answers.size(), 4u);
  EXPECT_EQ(truth_->total_requests(), 6);
  EXPECT_EQ(labeler->counters().labels_second_better.load(), 1u);
  EXPECT_EQ(labeler->counters().labels_first_better.load(), 1u);
  EXPECT_EQ(labeler->counters().inconsistent_answers.load(), 0u);
}

TEST_F(DoubleCheckHttpTest, PositionBiasedAnswersAreInconsistentAndNeverLabelled) {
  auto labeler = MakeChecked();
  truth_->Configure({{"position_bias", 1.0}});  // "Image 2", whatever the images
  for (const PairRequest& request : {Pair(), OtherPair()}) {
    auto result = labeler->LabelPair(request);
    ASSERT_TRUE(result.ok()) << result.status().ToString();
    EXPECT_FALSE(result->label.has_value());
    EXPECT_TRUE(result->inconsistent);
    EXPECT_EQ(result->invalid_reason.rfind("inconsistent: as asked Image 2 better (label 1); "
                                           "swapped Image 2 better (label 1)",
                                           0),
              0u)
        << result->invalid_reason;
    EXPECT_EQ(result->invalid_reason.find(kKey), std::string::npos);
    EXPECT_EQ(result->raw_answers.size(), 2u);
  }
  EXPECT_EQ(labeler->counters().inconsistent_answers.load(), 2u);
  EXPECT_EQ(labeler->counters().labels_second_better.load() +
                labeler->counters().labels_first_better.load() +
                labeler->counters().labels_equal.load(),
            0u);
  // Each conversation did give a label: the backend counts them, not the pair's fate.
  EXPECT_EQ(labeler->backends()[0]->counters().labels.load(), 4u);
  EXPECT_EQ(truth_->total_requests(), 4);
}

TEST_F(DoubleCheckHttpTest, BothConversationsComeFromTheCacheOnASecondRun) {
  truth_->Configure({{"position_bias", 0.5}, {"position_bias_seed", 3}});
  std::vector<PairResult> first_run;
  {
    auto labeler = MakeChecked();
    for (const PairRequest& request : {Pair(), OtherPair()}) {
      auto result = labeler->LabelPair(request);
      ASSERT_TRUE(result.ok()) << result.status().ToString();
      EXPECT_FALSE(result->cached);
      first_run.push_back(*result);
    }
    EXPECT_EQ(labeler->counters().cache_misses.load(), 4u);
  }
  const int64_t asked = truth_->total_requests();
  EXPECT_EQ(asked, 4);
  // A restarted labeler on the same database: the same answers (inconsistent ones included:
  // asking again would not change them), nothing sent to the VLM.
  db_.reset();
  auto labeler = MakeChecked();
  for (size_t i = 0; i < 2; ++i) {
    auto result = labeler->LabelPair(i == 0 ? Pair() : OtherPair());
    ASSERT_TRUE(result.ok()) << result.status().ToString();
    EXPECT_TRUE(result->cached);
    EXPECT_EQ(result->latency_ms, 0u);
    EXPECT_EQ(result->label, first_run[i].label);
    EXPECT_EQ(result->inconsistent, first_run[i].inconsistent);
    EXPECT_EQ(result->raw_answers, first_run[i].raw_answers);
  }
  EXPECT_EQ(labeler->counters().cache_hits.load(), 4u);
  EXPECT_EQ(labeler->counters().cache_misses.load(), 0u);
  EXPECT_EQ(truth_->total_requests(), asked);
}

TEST_F(DoubleCheckHttpTest, AnInvalidFirstAnswerIsNotAskedSwapped) {
  auto labeler = MakeChecked();
  truth_->Configure({{"mode", "garbage"}});
  auto result = labeler->LabelPair(Pair());
  ASSERT_TRUE(result.ok()) << result.status().ToString();
  EXPECT_FALSE(result->label.has_value());
  EXPECT_FALSE(result->inconsistent);
  EXPECT_TRUE(result->double_checked);
  EXPECT_EQ(result->invalid_reason.rfind("unparseable", 0), 0u) << result->invalid_reason;
  ASSERT_EQ(result->raw_answers.size(), 1u);
  EXPECT_EQ(result->raw_answers[0].rfind("[as asked: ", 0), 0u);
  EXPECT_EQ(truth_->total_requests(), 1);
}

TEST_F(LabelerHttpTest, BadRequestsAreInvalidArguments) {
  auto labeler = Make({Backend("gemini")}, {}, /*cache=*/false);
  PairRequest empty_goal = Pair();
  empty_goal.goal = "";
  EXPECT_EQ(labeler->LabelPair(empty_goal).status().code(), StatusCode::kInvalidArgument);
  PairRequest two_lines = Pair();
  two_lines.goal = "a\nb";
  EXPECT_EQ(labeler->LabelPair(two_lines).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(labeler->LabelPair(Pair("S9")).status().code(), StatusCode::kInvalidArgument);
  PairRequest unknown_backend = Pair();
  unknown_backend.backend = "openai";
  EXPECT_EQ(labeler->LabelPair(unknown_backend).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(fake_.total_requests(), 0);
}

}  // namespace
}  // namespace ar3l::testing

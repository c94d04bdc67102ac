// `ar3l-labeler eval` and `batch` end to end: the real binary against the fake VLM server
// (gemini and openai wire formats, truth from ../shared/datasets/vlm-pairs), a real reward
// server for --push, and a reward database written through storage for --from-db.
#include <gtest/gtest.h>

#include <chrono>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <thread>

#include "clients/cpp/reward_client.h"
#include "storage/database.h"
#include "tests/client/server_process.h"
#include "tests/labeler/command_runner.h"
#include "tests/labeler/fake_vlm.h"

namespace ar3l::testing {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

constexpr char kKey[] = "test-key-123";
constexpr char kKeyEnv[] = "AR3L_TEST_KEY";
const std::string kPairs = std::string(AR3L_SHARED_DIR) + "/datasets/vlm-pairs";

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream out;
  out << in.rdbuf();
  return out.str();
}

json ReadJson(const std::string& path) {
  json value = json::parse(ReadFile(path), nullptr, false);
  EXPECT_FALSE(value.is_discarded()) << path << " is not JSON";
  return value;
}

std::vector<std::string> Lines(const std::string& text) {
  std::vector<std::string> lines;
  std::stringstream in(text);
  std::string line;
  while (std::getline(in, line)) lines.push_back(line);
  return lines;
}

// RFC 4180 records (quoted fields may hold commas, quotes and line breaks).
std::vector<std::vector<std::string>> ParseCsv(const std::string& text) {
  std::vector<std::vector<std::string>> records;
  std::vector<std::string> record;
  std::string field;
  bool quoted = false;
  for (size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (quoted) {
      if (c == '"' && i + 1 < text.size() && text[i + 1] == '"') {
        field += '"';
        ++i;
      } else if (c == '"') {
        quoted = false;
      } else {
        field += c;
      }
    } else if (c == '"') {
      quoted = true;
    } else if (c == ',') {
      record.push_back(field);
      field.clear();
    } else if (c == '\n') {
      if (!field.empty() && field.back() == '\r') field.pop_back();
      record.push_back(field);
      records.push_back(record);
      record.clear();
      field.clear();
    } else {
      field += c;
    }
  }
  return records;
}

// Runs the labeler and the fake VLM (one per test suite; reset and configured per test) in a
// fresh temp directory per test.
class LabelerBatchTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    if (!fs::is_directory(kPairs)) return;
    fake_ = new FakeVlm({"--dataset", kPairs, "--api-key", kKey});
    const ::testing::AssertionResult started = fake_->Start();
    if (!started) {
      ADD_FAILURE() << started.message();
      delete fake_;
      fake_ = nullptr;
    }
  }
  static void TearDownTestSuite() {
    delete fake_;
    fake_ = nullptr;
  }

  void SetUp() override {
    if (!fs::is_directory(kPairs)) GTEST_SKIP() << kPairs << " is absent (needs ../shared)";
    ASSERT_NE(fake_, nullptr) << "the fake VLM did not start";
    std::string pattern = (fs::temp_directory_path() / "ar3l-batch-e2e-XXXXXX").string();
    ASSERT_NE(mkdtemp(pattern.data()), nullptr);
    dir_ = pattern;
    fake_->Reset();
    fake_->Configure(json::object());
  }
  void TearDown() override {
    if (!dir_.empty() && !HasFailure()) {
      std::error_code ignored;
      fs::remove_all(dir_, ignored);
    } else if (!dir_.empty()) {
      std::cerr << "kept " << dir_ << " for inspection\n";
    }
  }

  std::string File(const std::string& name) const { return dir_ + "/" + name; }
  std::string db() const { return File("labeler.db"); }

  // The backend flags for the fake, images sent byte for byte (SoftGym frames are 720x720).
  std::vector<std::string> Backend(const std::string& kind) const {
    return {"--backend",        kind,
            "--base-url",       fake_->base_url(),
            "--model",          kind == "gemini" ? "gemini-2.0-flash" : "gpt-4.1-nano",
            "--prompt",         "S1",
            "--api-key-env",    kKeyEnv,
            "--max-image-side", "1024"};
  }

  // Runs `ar3l-labeler <args>` with the key in the environment; remembers the output for
  // ExpectNoKeyAnywhere.
  CommandResult Run(const std::vector<std::string>& args) {
    std::vector<std::string> argv = {AR3L_LABELER_PATH};
    argv.insert(argv.end(), args.begin(), args.end());
    CommandResult result = RunCommand(argv, {{kKeyEnv, kKey}});
    outputs_ += result.out + result.err;
    return result;
  }

  CommandResult Eval(const std::string& backend, const std::vector<std::string>& extra,
                     const std::string& out = "results.json") {
    std::vector<std::string> args = {"eval", "--dataset", kPairs, "--db", db(), "--out", File(out)};
    for (const std::string& flag : Backend(backend)) args.push_back(flag);
    args.insert(args.end(), extra.begin(), extra.end());
    return Run(args);
  }

  CommandResult Batch(const std::vector<std::string>& extra,
                      const std::string& backend = "gemini") {
    std::vector<std::string> args = {"batch", "--dataset", kPairs, "--db", db()};
    for (const std::string& flag : Backend(backend)) args.push_back(flag);
    args.insert(args.end(), extra.begin(), extra.end());
    return Run(args);
  }

  std::vector<storage::BatchLabelRow> Rows(const std::string& job) {
    auto database = storage::Database::Open(db());
    EXPECT_TRUE(database.ok()) << database.status().ToString();
    if (!database.ok()) return {};
    auto rows = (*database)->batch_labels().List(job);
    EXPECT_TRUE(rows.ok()) << rows.status().ToString();
    return rows.ok() ? *rows : std::vector<storage::BatchLabelRow>();
  }

  static std::string BatchJob(const std::string& backend) {
    return "batch:" + fs::canonical(kPairs).string() + ":" + backend + ":" +
           (backend == "gemini" ? "gemini-2.0-flash" : "gpt-4.1-nano") + ":S1";
  }

  int64_t Requests() { return fake_->total_requests(); }

  // The key must not appear in anything the labeler wrote or printed.
  void ExpectNoKeyAnywhere() {
    EXPECT_EQ(outputs_.find(kKey), std::string::npos) << "the API key leaked into the output";
    for (const fs::directory_entry& entry : fs::directory_iterator(dir_)) {
      EXPECT_EQ(ReadFile(entry.path().string()).find(kKey), std::string::npos)
          << "the API key leaked into " << entry.path();
    }
  }

  static FakeVlm* fake_;
  std::string dir_;
  std::string outputs_;
};

FakeVlm* LabelerBatchTest::fake_ = nullptr;

int64_t Count(const std::vector<storage::BatchLabelRow>& rows,
              bool (*predicate)(const storage::BatchLabelRow&)) {
  return std::count_if(rows.begin(), rows.end(), predicate);
}

// Labels the server stored for the session (ModelInfo.labels_total reads its database; the
// session counters follow asynchronously, as the trainer loads them).
uint64_t StoredLabels(const client::RewardClient& client, const std::string& session) {
  auto info = client.GetModelInfo(session);
  EXPECT_TRUE(info.ok()) << info.error().ToString();
  return info.ok() ? info->labels_total() : 0;
}

bool IsLabelled(const storage::BatchLabelRow& row) {
  return row.status == storage::BatchItemStatus::kLabelled;
}
bool IsAsked(const storage::BatchLabelRow& row) { return !row.cached; }

// ---- eval -------------------------------------------------------------------------------------

TEST_F(LabelerBatchTest, EvalOracleOnAllEightHundredPairsIsPerfect) {
  const auto start = std::chrono::steady_clock::now();
  CommandResult result = Eval("gemini", {"--in-flight", "16"});
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  ASSERT_EQ(result.exit_code, 0) << result.err;
  std::cerr << "eval of 800 pairs (gemini, oracle, 16 in flight): " << seconds << " s, "
            << 800 / seconds << " pairs/s\n";
  const json results = ReadJson(File("results.json"));
  EXPECT_EQ(results["overall"]["accuracy"], 1.0);
  EXPECT_EQ(results["overall"]["n"], 800);
  EXPECT_TRUE(results["invalid_counts_as_wrong"].get<bool>());
  EXPECT_TRUE(results["complete"].get<bool>());
  ASSERT_EQ(results["tasks"].size(), 8u);
  for (const auto& [task, figures] : results["tasks"].items()) {
    EXPECT_EQ(figures["accuracy"], 1.0) << task;
    EXPECT_EQ(figures["label_1_accuracy"], 1.0) << task;
    EXPECT_EQ(figures["label_0_accuracy"], 1.0) << task;
    EXPECT_EQ(figures["n"], 100) << task;
    EXPECT_EQ(figures["invalid"], 0) << task;
    EXPECT_EQ(figures["confusion"]["tp"], 50) << task;
    EXPECT_EQ(figures["confusion"]["tn"], 50) << task;
    EXPECT_GT(figures["input_tokens"].get<int64_t>(), 0) << task;
  }
  // The dataset repeats some pairs: those come from the cache, the rest were asked once.
  EXPECT_EQ(Requests(), 800 - results["overall"]["cached"].get<int64_t>());
  const std::string markdown = ReadFile(File("results.md"));
  EXPECT_NE(markdown.find("| CartPole-v1 | 100 | 1.000 |"), std::string::npos) << markdown;
  EXPECT_NE(markdown.find("| overall | 800 | 1.000 |"), std::string::npos) << markdown;
  EXPECT_EQ(result.out, markdown);
  ExpectNoKeyAnywhere();
}

TEST_F(LabelerBatchTest, EvalAlwaysSecondIsHalfRightWithAllOfLabelOne) {
  fake_->Configure({{"mode", "always_second"}});
  CommandResult result = Eval("openai", {"--tasks", "CartPole-v1,milk_cow"});
  ASSERT_EQ(result.exit_code, 0) << result.err;
  const json results = ReadJson(File("results.json"));
  EXPECT_EQ(results["overall"]["accuracy"], 0.5);
  EXPECT_EQ(results["overall"]["label_1_accuracy"], 1.0);
  EXPECT_EQ(results["overall"]["label_0_accuracy"], 0.0);
  EXPECT_EQ(results["overall"]["confusion"]["fp"], 100);
  EXPECT_EQ(results["tasks"].size(), 2u);
  EXPECT_EQ(results["tasks"]["CartPole-v1"]["accuracy"], 0.5);
  ExpectNoKeyAnywhere();
}

TEST_F(LabelerBatchTest, EvalInvertTaskIsWrongOnThatTaskOnly) {
  fake_->Configure({{"mode", "invert_task"}, {"task", "milk_cow"}});
  CommandResult result = Eval("gemini", {"--tasks", "CartPole-v1,milk_cow", "--in-flight", "16"});
  ASSERT_EQ(result.exit_code, 0) << result.err;
  const json results = ReadJson(File("results.json"));
  EXPECT_EQ(results["tasks"]["milk_cow"]["accuracy"], 0.0);
  EXPECT_EQ(results["tasks"]["CartPole-v1"]["accuracy"], 1.0);
  EXPECT_EQ(results["overall"]["accuracy"], 0.5);
}

TEST_F(LabelerBatchTest, EvalChattyAnswersScoreLikePlainOnes) {
  for (const std::string backend : {"gemini", "openai"}) {
    SCOPED_TRACE(backend);
    fake_->Configure({{"style", "plain"}});
    CommandResult plain =
        Eval(backend, {"--tasks", "CartPole-v1,milk_cow", "--db", File(backend + "-plain.db")},
             backend + "-plain.json");
    ASSERT_EQ(plain.exit_code, 0) << plain.err;
    fake_->Configure({{"style", "chatty"}});
    CommandResult chatty =
        Eval(backend, {"--tasks", "CartPole-v1,milk_cow", "--db", File(backend + "-chatty.db")},
             backend + "-chatty.json");
    ASSERT_EQ(chatty.exit_code, 0) << chatty.err;
    const json a = ReadJson(File(backend + "-plain.json"));
    const json b = ReadJson(File(backend + "-chatty.json"));
    EXPECT_EQ(b["overall"]["accuracy"], 1.0);
    EXPECT_EQ(b["overall"]["invalid"], 0);
    for (const std::string task : {"CartPole-v1", "milk_cow"}) {
      EXPECT_EQ(a["tasks"][task]["accuracy"], b["tasks"][task]["accuracy"]) << task;
      EXPECT_EQ(a["tasks"][task]["confusion"], b["tasks"][task]["confusion"]) << task;
    }
  }
}

TEST_F(LabelerBatchTest, EvalGarbageAnswersAreAllInvalidAndWrong) {
  fake_->Configure({{"mode", "garbage"}});
  CommandResult result = Eval("gemini", {"--tasks", "hunt_cow", "--markdown", File("table.md")});
  ASSERT_EQ(result.exit_code, 0) << result.err;
  const json results = ReadJson(File("results.json"));
  EXPECT_EQ(results["overall"]["accuracy"], 0.0);
  EXPECT_EQ(results["overall"]["invalid"], 100);
  EXPECT_EQ(results["overall"]["invalid_rate"], 1.0);
  EXPECT_EQ(results["tasks"]["hunt_cow"]["invalid_rate"], 1.0);
  EXPECT_EQ(results["overall"]["labelled"], 0);
  EXPECT_TRUE(fs::exists(File("table.md")));
  EXPECT_FALSE(fs::exists(File("results.md")));
}

TEST_F(LabelerBatchTest, EvalRerunAsksNothingAndGivesTheSameResults) {
  CommandResult first = Eval("openai", {"--tasks", "shear_sheep"}, "first.json");
  ASSERT_EQ(first.exit_code, 0) << first.err;
  const int64_t asked = Requests();
  EXPECT_GT(asked, 0);
  CommandResult second = Eval("openai", {"--tasks", "shear_sheep"}, "second.json");
  ASSERT_EQ(second.exit_code, 0) << second.err;
  EXPECT_EQ(Requests(), asked);
  EXPECT_NE(second.err.find("100 already done"), std::string::npos) << second.err;
  EXPECT_EQ(ReadJson(File("first.json"))["tasks"], ReadJson(File("second.json"))["tasks"]);
}

// The job's results follow the settings: SoftGym frames (720x720) shrunk to 512 are unknown
// to the fake (its truth is by file hash, so it answers "second"); sent as they are, they are
// known. The second run asks again instead of reusing the first run's answers.
TEST_F(LabelerBatchTest, EvalAsksAgainWhenTheImageSettingsChange) {
  CommandResult shrunk =
      Eval("gemini", {"--tasks", "softgym_PassWater", "--max-image-side", "512"});
  ASSERT_EQ(shrunk.exit_code, 0) << shrunk.err;
  EXPECT_EQ(ReadJson(File("results.json"))["overall"]["accuracy"], 0.5);
  CommandResult full = Eval("gemini", {"--tasks", "softgym_PassWater"});
  ASSERT_EQ(full.exit_code, 0) << full.err;
  EXPECT_NE(full.err.find("100 asked again (settings changed)"), std::string::npos) << full.err;
  EXPECT_EQ(ReadJson(File("results.json"))["overall"]["accuracy"], 1.0);
}

// The order-swapped double check against a position-biased fake (oracle underneath): every
// accepted label is right, the biased answers are recorded as inconsistent (invalid, error
// "inconsistent: ..."), and the report gives acceptance and requests per accepted label.
TEST_F(LabelerBatchTest, EvalDoubleCheckDropsPositionBiasedAnswers) {
  fake_->Configure({{"position_bias", 0.5}, {"position_bias_seed", 1}});
  const std::vector<std::string> flags = {"--tasks", "CartPole-v1"};
  CommandResult plain = Eval("gemini", flags, "plain.json");
  ASSERT_EQ(plain.exit_code, 0) << plain.err;
  const json single = ReadJson(File("plain.json"))["overall"];
  EXPECT_LT(single["accuracy"].get<double>(), 0.9);  // about 1 - p / 2
  EXPECT_EQ(single["acceptance_rate"], 1.0);
  EXPECT_EQ(single["requests_per_accepted_label"], 1.0);
  EXPECT_EQ(single["inconsistent"], 0);
  EXPECT_FALSE(ReadJson(File("plain.json"))["double_check"].get<bool>());

  std::vector<std::string> checked_flags = flags;
  checked_flags.push_back("--double-check");
  CommandResult checked = Eval("gemini", checked_flags, "checked.json");
  ASSERT_EQ(checked.exit_code, 0) << checked.err;
  const json results = ReadJson(File("checked.json"));
  EXPECT_TRUE(results["double_check"].get<bool>());
  const json overall = results["overall"];
  const int64_t labelled = overall["labelled"].get<int64_t>();
  const int64_t inconsistent = overall["inconsistent"].get<int64_t>();
  EXPECT_GT(inconsistent, 20);  // about p of 100
  EXPECT_GT(labelled, 20);
  EXPECT_EQ(labelled + inconsistent, 100);
  EXPECT_EQ(overall["invalid"], inconsistent);
  EXPECT_EQ(overall["accepted_accuracy"], 1.0);
  EXPECT_DOUBLE_EQ(overall["acceptance_rate"].get<double>(), labelled / 100.0);
  EXPECT_EQ(overall["vlm_requests"], 200);  // two S1 conversations per pair
  EXPECT_DOUBLE_EQ(overall["requests_per_accepted_label"].get<double>(), 200.0 / labelled);
  EXPECT_NE(checked.err.find(std::to_string(inconsistent) + " of the invalid inconsistent"),
            std::string::npos)
      << checked.err;
  // Its own job (the plain one stays), each row with both orders' answers, marked.
  const std::vector<storage::BatchLabelRow> rows =
      Rows("eval:" + fs::canonical(kPairs).string() + ":gemini:gemini-2.0-flash:S1:double-check");
  ASSERT_EQ(rows.size(), 100u);
  for (const storage::BatchLabelRow& row : rows) {
    const json answers = json::parse(row.raw_answers);
    ASSERT_EQ(answers.size(), 2u) << row.item_key;
    EXPECT_EQ(answers[0].get<std::string>().rfind("[as asked: ", 0), 0u) << row.raw_answers;
    EXPECT_EQ(answers[1].get<std::string>().rfind("[swapped: ", 0), 0u) << row.raw_answers;
    if (row.status == storage::BatchItemStatus::kInvalid) {
      EXPECT_EQ(row.error.rfind("inconsistent: ", 0), 0u) << row.error;
      EXPECT_FALSE(row.label.has_value());
    } else {
      // Right: label 1 for truth 1; 0, or -1 for the set's identical frames, for truth 0.
      ASSERT_TRUE(row.label.has_value() && row.truth.has_value());
      EXPECT_EQ(*row.label == 1, *row.truth == 1) << row.item_key;
    }
  }
  // A rerun asks nothing: the results are stored, and both orders are in the cache.
  const int64_t asked = Requests();
  CommandResult rerun = Eval("gemini", checked_flags, "rerun.json");
  ASSERT_EQ(rerun.exit_code, 0) << rerun.err;
  EXPECT_NE(rerun.err.find("100 already done"), std::string::npos) << rerun.err;
  EXPECT_EQ(ReadJson(File("rerun.json"))["overall"], overall);
  CommandResult again =
      Eval("gemini", {"--tasks", "CartPole-v1", "--double-check", "--job", "x"}, "again.json");
  ASSERT_EQ(again.exit_code, 0) << again.err;
  EXPECT_EQ(ReadJson(File("again.json"))["overall"]["cached"], 100);
  EXPECT_EQ(Requests(), asked);
  ExpectNoKeyAnywhere();
}

// ---- batch ------------------------------------------------------------------------------------

TEST_F(LabelerBatchTest, BatchResumesWithoutAskingAgain) {
  CommandResult first = Batch({"--tasks", "CartPole-v1", "--limit", "20"});
  ASSERT_EQ(first.exit_code, 0) << first.err;
  std::vector<storage::BatchLabelRow> rows = Rows(BatchJob("gemini"));
  ASSERT_EQ(rows.size(), 20u);
  EXPECT_EQ(Requests(), Count(rows, IsAsked));
  std::map<std::string, int64_t> first_times;
  for (const auto& row : rows) first_times[row.item_key] = row.created_unix_ms;

  CommandResult second = Batch({"--tasks", "CartPole-v1"});
  ASSERT_EQ(second.exit_code, 0) << second.err;
  EXPECT_NE(second.err.find("20 already done"), std::string::npos) << second.err;
  rows = Rows(BatchJob("gemini"));
  ASSERT_EQ(rows.size(), 100u);
  EXPECT_EQ(Count(rows, IsLabelled), 100);
  // Every request of both runs is one row that was not a cache hit: nothing was asked twice.
  EXPECT_EQ(Requests(), Count(rows, IsAsked));
  for (const auto& row : rows) {
    auto it = first_times.find(row.item_key);
    if (it != first_times.end()) {
      EXPECT_EQ(row.created_unix_ms, it->second) << row.item_key;
    }
    EXPECT_EQ(row.label == 1, row.truth == 1) << row.item_key;
  }
  ExpectNoKeyAnywhere();
}

TEST_F(LabelerBatchTest, BatchExportsJsonlAndCsv) {
  fake_->Configure({{"style", "chatty"}});  // answers with quotes, commas and line breaks
  CommandResult result = Batch({"--tasks", "combat_spider", "--limit", "12", "--export-jsonl",
                                File("out.jsonl"), "--export-csv", File("out.csv")});
  ASSERT_EQ(result.exit_code, 0) << result.err;
  const std::vector<std::string> lines = Lines(ReadFile(File("out.jsonl")));
  ASSERT_EQ(lines.size(), 12u);
  std::set<std::string> keys;
  for (const std::string& line : lines) {
    const json item = json::parse(line);
    keys.insert(item["key"].get<std::string>());
    EXPECT_EQ(item["task"], "combat_spider");
    EXPECT_EQ(item["status"], "labelled");
    EXPECT_TRUE(item["truth"] == 0 || item["truth"] == 1) << line;
    EXPECT_EQ(item["correct"], true) << line;
    EXPECT_EQ(item["backend"], "gemini");
    EXPECT_EQ(item["model"], "gemini-2.0-flash");
    EXPECT_EQ(item["prompt_style"], "S1");
    EXPECT_EQ(item["raw_answers"].size(), 1u);
    EXPECT_TRUE(fs::exists(item["first"].get<std::string>()));
  }
  EXPECT_EQ(json::parse(lines[0])["key"], "combat_spider/0/0");
  EXPECT_EQ(json::parse(lines[1])["key"], "combat_spider/1/0");
  EXPECT_EQ(keys.size(), 12u);

  const auto records = ParseCsv(ReadFile(File("out.csv")));
  ASSERT_EQ(records.size(), 13u);
  const std::vector<std::string>& header = records[0];
  ASSERT_GE(header.size(), 10u);
  EXPECT_EQ(header[0], "job");
  EXPECT_EQ(header[1], "key");
  const size_t raw = std::find(header.begin(), header.end(), "raw_answers") - header.begin();
  const size_t truth = std::find(header.begin(), header.end(), "truth") - header.begin();
  const size_t correct = std::find(header.begin(), header.end(), "correct") - header.begin();
  ASSERT_LT(raw, header.size());
  for (size_t i = 1; i < records.size(); ++i) {
    ASSERT_EQ(records[i].size(), header.size()) << "record " << i;
    EXPECT_EQ(records[i][1], json::parse(lines[i - 1])["key"]);
    EXPECT_EQ(records[i][correct], "true");
    EXPECT_TRUE(records[i][truth] == "0" || records[i][truth] == "1");
    EXPECT_TRUE(json::parse(records[i][raw]).is_array()) << records[i][raw];
  }
  ExpectNoKeyAnywhere();
}

TEST_F(LabelerBatchTest, BatchKilledMidRunResumesAndLabelsEveryItemOnce) {
  constexpr int kInFlight = 4;
  fake_->Configure({{"latency_ms", 200}});
  const std::vector<std::string> args = {"--tasks", "CartPole-v1", "--in-flight",
                                         std::to_string(kInFlight)};
  std::vector<std::string> argv = {AR3L_LABELER_PATH, "batch", "--dataset", kPairs, "--db", db()};
  for (const std::string& flag : Backend("gemini")) argv.push_back(flag);
  argv.insert(argv.end(), args.begin(), args.end());
  ChildProcess child;
  ASSERT_TRUE(child.Start(argv, {{kKeyEnv, kKey}}));
  // Kill once a few items are committed (100 items at 4 x 5/s take about 5 s).
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  size_t committed = 0;
  while (std::chrono::steady_clock::now() < deadline && committed < 12) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    if (fs::exists(db())) committed = Rows(BatchJob("gemini")).size();
  }
  EXPECT_EQ(child.Kill(), 128 + SIGKILL) << child.ReadErr();
  committed = Rows(BatchJob("gemini")).size();
  EXPECT_GE(committed, 12u);
  EXPECT_LT(committed, 100u);

  fake_->Configure(json::object());
  CommandResult rerun = Batch(args);
  ASSERT_EQ(rerun.exit_code, 0) << rerun.err;
  const std::vector<storage::BatchLabelRow> rows = Rows(BatchJob("gemini"));
  ASSERT_EQ(rows.size(), 100u);
  std::set<std::string> keys;
  for (const auto& row : rows) keys.insert(row.item_key);
  EXPECT_EQ(keys.size(), 100u);
  EXPECT_EQ(Count(rows, IsLabelled), 100);
  // Only the calls in flight at the kill were asked twice.
  EXPECT_LE(Requests(), 100 + kInFlight);
  EXPECT_LE(Requests(), Count(rows, IsAsked) + kInFlight);
  ExpectNoKeyAnywhere();
}

// SIGTERM cancels the in-flight calls: a prompt exit 1, nothing recorded for the abandoned
// items (they are not failures), the finished ones kept.
TEST_F(LabelerBatchTest, BatchStopsPromptlyOnSigterm) {
  fake_->Configure({{"latency_ms", 1000}});
  std::vector<std::string> argv = {
      AR3L_LABELER_PATH, "batch",       "--dataset",   kPairs, "--db", db(),
      "--tasks",         "shear_sheep", "--in-flight", "4"};
  for (const std::string& flag : Backend("gemini")) argv.push_back(flag);
  ChildProcess child;
  ASSERT_TRUE(child.Start(argv, {{kKeyEnv, kKey}}));
  std::this_thread::sleep_for(std::chrono::milliseconds(2500));
  ASSERT_EQ(kill(child.pid(), SIGTERM), 0);
  const auto signalled = std::chrono::steady_clock::now();
  EXPECT_EQ(child.Wait(std::chrono::seconds(20)), 1) << child.ReadErr();
  EXPECT_LT(std::chrono::steady_clock::now() - signalled, std::chrono::seconds(3));
  EXPECT_NE(child.ReadErr().find("stopped: interrupted"), std::string::npos) << child.ReadErr();
  const std::vector<storage::BatchLabelRow> rows = Rows(BatchJob("gemini"));
  EXPECT_GE(rows.size(), 4u);
  EXPECT_LT(rows.size(), 100u);
  EXPECT_EQ(Count(rows, IsLabelled), static_cast<int64_t>(rows.size()));
}

TEST_F(LabelerBatchTest, BatchStopsAtTheQueryBudgetAndKeepsWhatItDid) {
  CommandResult result = Batch({"--tasks", "hunt_cow", "--max-queries", "5"});
  EXPECT_EQ(result.exit_code, 1) << result.err;
  EXPECT_NE(result.err.find("budget"), std::string::npos) << result.err;
  EXPECT_NE(result.err.find("rerun to resume"), std::string::npos) << result.err;
  std::vector<storage::BatchLabelRow> rows = Rows(BatchJob("gemini"));
  EXPECT_EQ(Count(rows, IsAsked), 5);
  EXPECT_EQ(Count(rows, IsLabelled), static_cast<int64_t>(rows.size()));
  EXPECT_EQ(Requests(), 5);
  // What was done is kept: without the cap the rest is labelled and those 5 are not asked again.
  CommandResult rest = Batch({"--tasks", "hunt_cow"});
  ASSERT_EQ(rest.exit_code, 0) << rest.err;
  rows = Rows(BatchJob("gemini"));
  EXPECT_EQ(Count(rows, IsLabelled), 100);
  EXPECT_EQ(Requests(), Count(rows, IsAsked));
}

TEST_F(LabelerBatchTest, BatchPushesLabelsIntoARewardSessionOnce) {
  ServerProcess server;
  ASSERT_TRUE(server.Start());
  auto client = client::RewardClient::Connect(server.address());
  ASSERT_TRUE(client.ok());
  v1::SessionConfig config;
  config.set_goal("balance the brown pole on the black cart to be upright");
  ASSERT_TRUE(client->CreateSession("cartpole", config).ok());

  CommandResult result =
      Batch({"--tasks", "CartPole-v1", "--limit", "10", "--push", server.address(),
             "--push-session", "cartpole", "--push-chunk", "4"});
  ASSERT_EQ(result.exit_code, 0) << result.err;
  EXPECT_NE(result.err.find("10 accepted, 0 rejected"), std::string::npos) << result.err;
  EXPECT_EQ(StoredLabels(*client, "cartpole"), 10u);

  // Push only (no dataset): the job's labels went there already, nothing is sent twice.
  CommandResult again = Run({"batch", "--db", db(), "--job", BatchJob("gemini"), "--push",
                             server.address(), "--push-session", "cartpole"});
  ASSERT_EQ(again.exit_code, 0) << again.err;
  EXPECT_NE(again.err.find("10 already pushed, 0 accepted"), std::string::npos) << again.err;
  EXPECT_EQ(StoredLabels(*client, "cartpole"), 10u);

  CommandResult unknown = Run({"batch", "--db", db(), "--job", BatchJob("gemini"), "--push",
                               server.address(), "--push-session", "nope"});
  EXPECT_EQ(unknown.exit_code, 1);
  EXPECT_NE(unknown.err.find("NOT_FOUND"), std::string::npos) << unknown.err;
  ExpectNoKeyAnywhere();
}

// An item whose image cannot be read at push time is reported as rejected (exit 1) and sent
// by a later push, once readable; the others are not sent twice.
TEST_F(LabelerBatchTest, BatchPushRetriesItemsThatCouldNotBeSent) {
  const std::string data = File("pairs");
  for (const std::string name : {"00.png", "01.png", "10.png", "11.png", "20.png", "21.png"}) {
    fs::create_directories(data + "/CartPole-v1/1");
    fs::copy_file(kPairs + "/CartPole-v1/1/" + name, data + "/CartPole-v1/1/" + name);
  }
  ServerProcess server;
  ASSERT_TRUE(server.Start());
  auto client = client::RewardClient::Connect(server.address());
  ASSERT_TRUE(client.ok());
  v1::SessionConfig config;
  config.set_goal("balance the pole");
  ASSERT_TRUE(client->CreateSession("s", config).ok());
  std::vector<std::string> args = {"batch", "--dataset", data, "--db", db(), "--job", "copy"};
  for (const std::string& flag : Backend("gemini")) args.push_back(flag);
  CommandResult labelled = Run(args);
  ASSERT_EQ(labelled.exit_code, 0) << labelled.err;

  fs::rename(data + "/CartPole-v1/1/11.png", File("aside.png"));
  const std::vector<std::string> push = {
      "batch", "--db", db(), "--job", "copy", "--push", server.address(), "--push-session", "s"};
  CommandResult first = Run(push);
  EXPECT_EQ(first.exit_code, 1);
  EXPECT_NE(first.err.find("2 accepted, 1 rejected"), std::string::npos) << first.err;
  EXPECT_NE(first.err.find("rejected CartPole-v1/1/1: NOT_FOUND"), std::string::npos) << first.err;
  fs::rename(File("aside.png"), data + "/CartPole-v1/1/11.png");
  CommandResult second = Run(push);
  ASSERT_EQ(second.exit_code, 0) << second.err;
  EXPECT_NE(second.err.find("2 already pushed, 1 accepted"), std::string::npos) << second.err;
  EXPECT_EQ(StoredLabels(*client, "s"), 3u);
}

// --from-db: pairs of a session's stored frames, labelled with the session's goal (scripted
// teacher: from the frames' ground truth) and pushed back with their images.
TEST_F(LabelerBatchTest, BatchLabelsPairsOfARewardSessionsFrames) {
  const std::string reward_db = File("reward.db");
  {
    auto database = storage::Database::Open(reward_db);
    ASSERT_TRUE(database.ok()) << database.status().ToString();
    storage::Session session;
    session.id = "s1";
    session.goal = "balance the brown pole on the black cart to be upright";
    ASSERT_TRUE((*database)->sessions().Create(session, 1).ok());
    for (int i = 0; i < 8; ++i) {
      storage::Frame frame;
      frame.env_id = "0";
      frame.episode_id = "e";
      frame.step = i;
      frame.data = ReadFile(kPairs + "/CartPole-v1/1/" + std::to_string(i) + "1.png");
      frame.ground_truth = i;
      ASSERT_TRUE((*database)->frames().Insert("s1", frame, 1).ok());
    }
  }
  ServerProcess server;
  ASSERT_TRUE(server.Start());
  auto client = client::RewardClient::Connect(server.address());
  ASSERT_TRUE(client.ok());
  v1::SessionConfig config;
  config.set_goal("balance the pole");
  ASSERT_TRUE(client->CreateSession("trainer", config).ok());

  CommandResult result =
      Run({"batch", "--from-db", reward_db, "--session", "s1", "--pairs", "12", "--seed", "3",
           "--db", db(), "--backend", "scripted", "--export-jsonl", File("frames.jsonl"), "--push",
           server.address(), "--push-session", "trainer"});
  ASSERT_EQ(result.exit_code, 0) << result.err;
  const std::vector<std::string> lines = Lines(ReadFile(File("frames.jsonl")));
  ASSERT_EQ(lines.size(), 12u);
  for (const std::string& line : lines) {
    const json item = json::parse(line);
    EXPECT_EQ(item["task"], "s1");
    EXPECT_EQ(item["first"].get<std::string>().rfind("frame:", 0), 0u) << line;
    EXPECT_EQ(item["label"], item["truth"]) << line;  // the rational scripted teacher
  }
  EXPECT_EQ(StoredLabels(*client, "trainer"), 12u);

  // The same seed gives the same job: nothing to do on a rerun.
  CommandResult rerun = Run({"batch", "--from-db", reward_db, "--session", "s1", "--pairs", "12",
                             "--seed", "3", "--db", db(), "--backend", "scripted"});
  ASSERT_EQ(rerun.exit_code, 0) << rerun.err;
  EXPECT_NE(rerun.err.find("12 already done"), std::string::npos) << rerun.err;
}

// ---- usage ------------------------------------------------------------------------------------

TEST_F(LabelerBatchTest, UsageErrorsExitTwoAndHelpExitsZero) {
  for (const std::string command : {"batch", "eval"}) {
    std::vector<std::string> base = {command, "--dataset", kPairs, "--db", db()};
    if (command == "eval") base.insert(base.end(), {"--out", File("x.json")});
    auto with = [&base](std::vector<std::string> extra) {
      std::vector<std::string> args = base;
      args.insert(args.end(), extra.begin(), extra.end());
      return args;
    };
    CommandResult unknown = Run(with({"--frobnicate", "1"}));
    EXPECT_EQ(unknown.exit_code, 2) << command;
    EXPECT_NE(unknown.err.find("unknown flag --frobnicate"), std::string::npos) << unknown.err;
    EXPECT_NE(unknown.err.find("--help"), std::string::npos) << unknown.err;
    CommandResult help = Run({command, "--help"});
    EXPECT_EQ(help.exit_code, 0) << command;
    EXPECT_NE(help.out.find("--dataset"), std::string::npos) << command;
    EXPECT_NE(help.out.find("--in-flight"), std::string::npos) << command;
    EXPECT_NE(help.out.find("--max-queries"), std::string::npos) << command;  // common flags
    CommandResult task = Run(with({"--tasks", "no_such_task"}));
    EXPECT_EQ(task.exit_code, 2) << task.err;
    EXPECT_NE(task.err.find("no_such_task"), std::string::npos) << task.err;
  }
  EXPECT_EQ(Run({"eval", "--dataset", kPairs, "--db", db()}).exit_code, 2);  // no --out
  EXPECT_EQ(Run({"batch", "--dataset", kPairs, "--from-db", db(), "--session", "s"}).exit_code, 2);
  EXPECT_EQ(Run({"batch", "--db", db()}).exit_code, 2);  // nothing to do
  EXPECT_EQ(Run({"batch", "--dataset", kPairs, "--in-flight", "0"}).exit_code, 2);
  for (const std::string command : {"batch", "eval", "serve"}) {
    CommandResult bad = Run({command, "--double-check=maybe"});
    EXPECT_EQ(bad.exit_code, 2) << command << ": " << bad.err;
    EXPECT_NE(bad.err.find("--double-check: \"maybe\" is not true or false"), std::string::npos)
        << command << ": " << bad.err;
    CommandResult help = Run({command, "--help"});
    EXPECT_NE(help.out.find("--double-check"), std::string::npos) << command;
  }
}

}  // namespace
}  // namespace ar3l::testing

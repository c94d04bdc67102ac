// In-process tests of the batch/eval machinery: reading pair folders and reward-session
// frames, the job runner with the scripted teacher, the accuracy report, exports, the pool
// and the progress line.
#include <gtest/gtest.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <set>

#include "common/image.h"
#include "services/labeler/offline/batch_export.h"
#include "services/labeler/offline/batch_job.h"
#include "services/labeler/offline/eval_report.h"
#include "services/labeler/offline/label_pool.h"
#include "services/labeler/offline/pair_dataset.h"
#include "services/labeler/offline/progress.h"
#include "storage/database.h"

namespace ar3l::labeler {
namespace {

namespace fs = std::filesystem;
using storage::BatchItemStatus;
using storage::BatchLabelRow;

const std::string kPairs = std::string(AR3L_SHARED_DIR) + "/datasets/vlm-pairs";

class TempDir {
 public:
  TempDir() {
    std::string pattern = (fs::temp_directory_path() / "ar3l-batch-XXXXXX").string();
    path_ = mkdtemp(pattern.data()) != nullptr ? pattern : "";
  }
  ~TempDir() {
    std::error_code ignored;
    fs::remove_all(path_, ignored);
  }
  std::string File(const std::string& name) const { return path_ + "/" + name; }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

// A small PNG whose pixels depend on `seed`.
std::string Png(int seed) {
  cv::Mat rgb(8, 8, CV_8UC3, cv::Scalar(seed * 7 % 256, seed * 13 % 256, seed * 29 % 256));
  StatusOr<std::string> png = EncodeRgb(rgb, ImageEncoding::kPng);
  EXPECT_TRUE(png.ok()) << png.status().ToString();
  return png.ok() ? *png : "";
}

void WriteFile(const std::string& path, const std::string& bytes) {
  fs::create_directories(fs::path(path).parent_path());
  std::ofstream(path, std::ios::binary) << bytes;
}

// task/<label>/<id>0.png and <id>1.png for each (label, id).
void WritePairs(const std::string& root, const std::string& task,
                const std::vector<std::pair<int, std::string>>& pairs) {
  int seed = 0;
  for (const auto& [label, id] : pairs) {
    const std::string folder = root + "/" + task + "/" + std::to_string(label) + "/";
    WriteFile(folder + id + "0.png", Png(++seed));
    WriteFile(folder + id + "1.png", Png(++seed));
  }
}

std::vector<std::string> Keys(const std::vector<BatchItem>& items) {
  std::vector<std::string> keys;
  for (const BatchItem& item : items) keys.push_back(item.key);
  return keys;
}

TEST(PairFolderTest, RealDatasetHasEightTasksOfOneHundredPairsInterleaved) {
  if (!fs::is_directory(kPairs)) GTEST_SKIP() << kPairs << " is absent (needs ../shared)";
  PairFolderOptions options;
  options.dir = kPairs;
  StatusOr<std::vector<BatchItem>> items = ReadPairFolder(options);
  ASSERT_TRUE(items.ok()) << items.status().ToString();
  ASSERT_EQ(items->size(), 800u);
  std::map<std::string, int> per_task;
  std::set<std::string> keys;
  for (const BatchItem& item : *items) {
    ++per_task[item.task];
    keys.insert(item.key);
    ASSERT_TRUE(item.truth.has_value());
    EXPECT_EQ(item.goal, DefaultGoals().at(item.task));
    EXPECT_TRUE(fs::exists(item.first_ref)) << item.first_ref;
    EXPECT_EQ(item.ground_truth_second, std::optional<double>(*item.truth));
  }
  EXPECT_EQ(keys.size(), 800u);
  EXPECT_EQ(per_task.size(), 8u);
  for (const auto& [task, count] : per_task) EXPECT_EQ(count, 100) << task;
  EXPECT_EQ((*items)[0].key, "CartPole-v1/0/0");
  EXPECT_EQ((*items)[1].key, "CartPole-v1/1/0");
  EXPECT_EQ((*items)[2].key, "CartPole-v1/0/1");
  EXPECT_EQ((*items)[20].key, "CartPole-v1/0/10");  // numeric order: 0..9 before 10
  EXPECT_EQ((*items)[0].first_ref, fs::canonical(kPairs).string() + "/CartPole-v1/0/00.png");
  EXPECT_EQ((*items)[0].second_ref, fs::canonical(kPairs).string() + "/CartPole-v1/0/01.png");
}

TEST(PairFolderTest, TasksFilterAndUnknownTask) {
  if (!fs::is_directory(kPairs)) GTEST_SKIP() << kPairs << " is absent (needs ../shared)";
  PairFolderOptions options;
  options.dir = kPairs;
  options.tasks = {"milk_cow", "CartPole-v1"};
  StatusOr<std::vector<BatchItem>> items = ReadPairFolder(options);
  ASSERT_TRUE(items.ok()) << items.status().ToString();
  ASSERT_EQ(items->size(), 200u);
  EXPECT_EQ(items->front().task, "CartPole-v1");
  EXPECT_EQ(items->back().task, "milk_cow");
  options.tasks = {"no_such_task"};
  EXPECT_EQ(ReadPairFolder(options).status().code(), StatusCode::kInvalidArgument);
}

TEST(PairFolderTest, SyntheticFolderOrderGoalsAndErrors) {
  TempDir dir;
  WritePairs(dir.path(), "mytask", {{0, "10"}, {0, "2"}, {1, "2"}});
  PairFolderOptions options;
  options.dir = dir.path();
  StatusOr<std::vector<BatchItem>> items = ReadPairFolder(options);
  EXPECT_EQ(items.status().code(), StatusCode::kInvalidArgument);  // no goal for mytask
  EXPECT_NE(items.status().message().find("mytask"), std::string::npos);
  options.goals = {{"mytask", "do it"}};
  items = ReadPairFolder(options);
  ASSERT_TRUE(items.ok()) << items.status().ToString();
  EXPECT_EQ(Keys(*items), (std::vector<std::string>{"mytask/0/2", "mytask/1/2", "mytask/0/10"}));
  EXPECT_EQ(items->front().goal, "do it");
  options.goal = "override";
  items = ReadPairFolder(options);
  ASSERT_TRUE(items.ok());
  EXPECT_EQ(items->front().goal, "override");

  fs::remove(dir.File("mytask/1/21.png"));
  items = ReadPairFolder(options);
  EXPECT_EQ(items.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(items.status().message().find("lacks Image 2"), std::string::npos);
  options.dir = dir.File("missing");
  EXPECT_EQ(ReadPairFolder(options).status().code(), StatusCode::kNotFound);
}

TEST(GoalsFileTest, ReadsTabSeparatedLines) {
  TempDir dir;
  WriteFile(dir.File("goals.tsv"), "# comment\n\ntask_a\topen the door\ntask_b\t  fold it \n");
  StatusOr<std::map<std::string, std::string>> goals = ReadGoalsFile(dir.File("goals.tsv"));
  ASSERT_TRUE(goals.ok()) << goals.status().ToString();
  EXPECT_EQ(goals->size(), 2u);
  EXPECT_EQ(goals->at("task_a"), "open the door");
  EXPECT_EQ(goals->at("task_b"), "fold it");
  WriteFile(dir.File("bad.tsv"), "task_a open the door\n");
  EXPECT_EQ(ReadGoalsFile(dir.File("bad.tsv")).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(ReadGoalsFile(dir.File("none.tsv")).status().code(), StatusCode::kNotFound);
}

// A reward database with one session of `frames` PNG frames, frame i with ground truth i.
std::unique_ptr<storage::Database> RewardDb(const std::string& path, int frames) {
  auto db = storage::Database::Open(path);
  EXPECT_TRUE(db.ok()) << db.status().ToString();
  storage::Session session;
  session.id = "s1";
  session.goal = "reach the top";
  EXPECT_TRUE((*db)->sessions().Create(session, 1).ok());
  for (int i = 0; i < frames; ++i) {
    storage::Frame frame;
    frame.env_id = "e";
    frame.episode_id = "ep";
    frame.step = i;
    frame.data = Png(i);
    frame.ground_truth = i;
    EXPECT_TRUE((*db)->frames().Insert("s1", frame, 1).ok());
  }
  return std::move(*db);
}

TEST(FramePairsTest, SamplingIsDeterministicDistinctAndCapped) {
  TempDir dir;
  std::unique_ptr<storage::Database> db = RewardDb(dir.File("reward.db"), 6);
  FramePairOptions options;
  options.session_id = "s1";
  options.pairs = 10;
  options.seed = 7;
  StatusOr<std::vector<BatchItem>> a = SampleFramePairs(*db, options);
  StatusOr<std::vector<BatchItem>> b = SampleFramePairs(*db, options);
  ASSERT_TRUE(a.ok()) << a.status().ToString();
  ASSERT_TRUE(b.ok());
  EXPECT_EQ(Keys(*a), Keys(*b));
  ASSERT_EQ(a->size(), 10u);
  std::set<std::pair<std::string, std::string>> unordered;
  for (const BatchItem& item : *a) {
    EXPECT_NE(item.first_ref, item.second_ref);
    EXPECT_EQ(item.goal, "reach the top");
    EXPECT_EQ(item.task, "s1");
    ASSERT_TRUE(item.truth.has_value());
    EXPECT_EQ(*item.truth, *item.ground_truth_second > *item.ground_truth_first ? 1 : 0);
    unordered.insert(std::minmax(item.first_ref, item.second_ref));
  }
  EXPECT_EQ(unordered.size(), 10u);
  options.seed = 8;
  StatusOr<std::vector<BatchItem>> c = SampleFramePairs(*db, options);
  ASSERT_TRUE(c.ok());
  EXPECT_NE(Keys(*a), Keys(*c));
  options.pairs = 1000;
  StatusOr<std::vector<BatchItem>> all = SampleFramePairs(*db, options);
  ASSERT_TRUE(all.ok());
  EXPECT_EQ(all->size(), 15u);  // 6 * 5 / 2
  options.goal = "custom";
  options.session_id = "nope";
  EXPECT_EQ(SampleFramePairs(*db, options).status().code(), StatusCode::kNotFound);
}

TEST(ImageLoaderTest, FilesAndFrames) {
  TempDir dir;
  std::unique_ptr<storage::Database> db = RewardDb(dir.File("reward.db"), 2);
  WriteFile(dir.File("a.png"), Png(3));
  WriteFile(dir.File("b.txt"), "not an image");
  const ImageLoader files(nullptr);
  StatusOr<LoadedImage> png = files.Load(dir.File("a.png"));
  ASSERT_TRUE(png.ok()) << png.status().ToString();
  EXPECT_EQ(png->encoding, ImageEncoding::kPng);
  EXPECT_EQ(png->bytes, Png(3));
  EXPECT_EQ(files.Load(dir.File("b.txt")).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(files.Load(dir.File("c.png")).status().code(), StatusCode::kNotFound);
  EXPECT_EQ(files.Load("frame:1").status().code(), StatusCode::kFailedPrecondition);
  const ImageLoader frames(db.get());
  StatusOr<LoadedImage> frame = frames.Load("frame:2");
  ASSERT_TRUE(frame.ok()) << frame.status().ToString();
  EXPECT_EQ(frame->bytes, Png(1));
  EXPECT_EQ(frame->ground_truth, std::optional<double>(1));
  EXPECT_EQ(frames.Load("frame:99").status().code(), StatusCode::kNotFound);
  EXPECT_EQ(frames.Load("frame:x").status().code(), StatusCode::kInvalidArgument);
}

BatchLabelRow ResultRow(const std::string& key, std::optional<int> truth, BatchItemStatus status,
                        std::optional<int> label) {
  BatchLabelRow row;
  row.job = "j";
  row.item_key = key;
  row.task = key.substr(0, key.find('/'));
  row.truth = truth;
  row.status = status;
  row.label = label;
  row.latency_ms = 100;
  row.input_tokens = 10;
  row.output_tokens = 1;
  return row;
}

TEST(EvalReportTest, AccuracyConfusionAndInvalidCountAsWrong) {
  std::vector<BatchItem> items;
  std::vector<BatchLabelRow> rows;
  auto add = [&](const std::string& key, int truth, BatchItemStatus status,
                 std::optional<int> label) {
    BatchItem item;
    item.key = key;
    item.task = key.substr(0, key.find('/'));
    item.truth = truth;
    items.push_back(item);
    rows.push_back(ResultRow(key, truth, status, label));
  };
  add("a/1", 1, BatchItemStatus::kLabelled, 1);   // tp
  add("a/2", 1, BatchItemStatus::kLabelled, 0);   // fn
  add("a/3", 0, BatchItemStatus::kLabelled, -1);  // equal -> 0: tn
  add("a/4", 0, BatchItemStatus::kLabelled, 1);   // fp
  add("a/5", 0, BatchItemStatus::kInvalid, std::nullopt);
  add("b/1", 1, BatchItemStatus::kFailed, std::nullopt);
  add("b/2", 0, BatchItemStatus::kLabelled, 0);  // tn
  rows.back().cached = true;
  BatchItem not_run;
  not_run.key = "b/3";
  not_run.task = "b";
  not_run.truth = 1;
  items.push_back(not_run);
  rows.push_back(ResultRow("other/1", 1, BatchItemStatus::kLabelled, 1));  // not in `items`

  const EvalReport report = BuildEvalReport(items, rows);
  EXPECT_EQ(report.items, 8u);
  EXPECT_EQ(report.not_run, 1u);
  const AccuracyStats& a = report.tasks.at("a");
  EXPECT_EQ(a.n, 5u);
  EXPECT_EQ(a.correct, 2u);
  EXPECT_DOUBLE_EQ(*a.accuracy(), 0.4);
  EXPECT_DOUBLE_EQ(*a.label_1_accuracy(), 0.5);
  EXPECT_DOUBLE_EQ(*a.label_0_accuracy(), 1.0 / 3);
  EXPECT_EQ(a.tp, 1u);
  EXPECT_EQ(a.fn, 1u);
  EXPECT_EQ(a.tn, 1u);
  EXPECT_EQ(a.fp, 1u);
  EXPECT_EQ(a.invalid, 1u);
  EXPECT_EQ(a.answered_equal, 1u);
  const AccuracyStats& b = report.tasks.at("b");
  EXPECT_EQ(b.n, 2u);
  EXPECT_EQ(b.failed, 1u);
  EXPECT_EQ(b.cached, 1u);
  EXPECT_EQ(b.timed, 0u);  // the failed and the cached item carry no latency
  EXPECT_EQ(report.overall.n, 7u);
  EXPECT_EQ(report.overall.correct, 3u);
  EXPECT_EQ(report.overall.input_tokens, 70u);
  EXPECT_EQ(report.tasks.count("other"), 0u);

  EvalContext context;
  context.job = "j";
  context.backend = "gemini";
  context.model = "m";
  context.prompt_style = "S1";
  const nlohmann::json json = nlohmann::json::parse(EvalReportJson(report, context));
  EXPECT_TRUE(json["invalid_counts_as_wrong"].get<bool>());
  EXPECT_FALSE(json["complete"].get<bool>());
  EXPECT_DOUBLE_EQ(json["overall"]["accuracy"].get<double>(), 3.0 / 7);
  EXPECT_DOUBLE_EQ(json["tasks"]["a"]["invalid_rate"].get<double>(), 0.2);
  EXPECT_EQ(json["tasks"]["a"]["confusion"]["fp"].get<int>(), 1);
  EXPECT_DOUBLE_EQ(json["tasks"]["a"]["latency_ms_mean"].get<double>(), 100);
  EXPECT_TRUE(json["tasks"]["b"]["latency_ms_mean"].is_null());
  EXPECT_DOUBLE_EQ(json["overall"]["mean_task_accuracy"].get<double>(), (0.4 + 0.5) / 2);
  const std::string markdown = EvalReportMarkdown(report, context);
  EXPECT_NE(markdown.find("| a | 5 | 0.400 | 0.500 | 0.333 | 1 | 1 | 1 | 1 | 1 | 0 |"),
            std::string::npos)
      << markdown;
  EXPECT_NE(markdown.find("| overall | 7 |"), std::string::npos);
  EXPECT_NE(markdown.find("Incomplete"), std::string::npos);
}

TEST(ExportTest, CsvFieldsAreQuotedOnlyWhenNeeded) {
  EXPECT_EQ(CsvField("plain"), "plain");
  EXPECT_EQ(CsvField("a,b"), "\"a,b\"");
  EXPECT_EQ(CsvField("say \"2\""), "\"say \"\"2\"\"\"");
  EXPECT_EQ(CsvField("two\nlines"), "\"two\nlines\"");
}

TEST(ExportTest, JsonRowCarriesTruthPredictionAndAnswers) {
  BatchLabelRow row = ResultRow("t/1", 0, BatchItemStatus::kLabelled, -1);
  row.raw_answers = R"(["There is no difference.","0"])";
  nlohmann::json json = nlohmann::json::parse(RowToJson(row));
  EXPECT_EQ(json["key"], "t/1");
  EXPECT_EQ(json["truth"], 0);
  EXPECT_EQ(json["label"], -1);
  EXPECT_EQ(json["predicted"], 0);
  EXPECT_EQ(json["correct"], true);
  EXPECT_EQ(json["raw_answers"].size(), 2u);
  row = ResultRow("t/2", std::nullopt, BatchItemStatus::kInvalid, std::nullopt);
  row.raw_answers = "not json";
  json = nlohmann::json::parse(RowToJson(row));
  EXPECT_TRUE(json["truth"].is_null());
  EXPECT_TRUE(json["correct"].is_null());
  EXPECT_EQ(json["raw_answers"][0], "not json");
}

TEST(LabelPoolTest, RunsEveryIndexOnceAndStopsHandingOut) {
  std::vector<std::atomic<int>> seen(100);
  EXPECT_EQ(RunInParallel(100, 8,
                          [&](size_t i) {
                            seen[i].fetch_add(1);
                            return true;
                          }),
            100u);
  for (const auto& count : seen) EXPECT_EQ(count.load(), 1);
  std::atomic<int> calls{0};
  const size_t handed = RunInParallel(1000, 4, [&](size_t i) {
    calls.fetch_add(1);
    return i < 10;
  });
  EXPECT_LT(handed, 1000u);
  EXPECT_EQ(handed, static_cast<size_t>(calls.load()));
  EXPECT_EQ(RunInParallel(0, 4, [](size_t) { return true; }), 0u);
}

TEST(ProgressTest, LineShowsCountsAndDurationFormat) {
  EXPECT_EQ(FormatDuration(0), "0:00:00");
  EXPECT_EQ(FormatDuration(3723), "1:02:03");
  std::FILE* sink = std::tmpfile();
  Progress progress("eval", 4, false, std::chrono::seconds(0), sink);
  progress.Count(false, false);
  progress.Count(true, false);
  progress.Count(false, true);
  const std::string line = progress.Line();
  EXPECT_EQ(line.rfind("eval 3/4  ", 0), 0u) << line;
  EXPECT_NE(line.find("failed 1  invalid 1"), std::string::npos) << line;
  std::fclose(sink);
}

// The job runner in-process with the scripted teacher, which answers from the scores the
// dataset label implies: everything is labelled correctly, and a rerun asks nothing.
TEST(BatchJobTest, ScriptedJobLabelsEverythingAndRerunSkipsIt) {
  TempDir dir;
  WritePairs(dir.path(), "t", {{0, "1"}, {1, "1"}, {0, "2"}, {1, "2"}, {1, "3"}});
  PairFolderOptions folder;
  folder.dir = dir.path();
  folder.goal = "win";
  StatusOr<std::vector<BatchItem>> items = ReadPairFolder(folder);
  ASSERT_TRUE(items.ok()) << items.status().ToString();
  auto db = storage::Database::Open(dir.File("labeler.db"));
  ASSERT_TRUE(db.ok());
  BackendConfig scripted;
  auto labeler = Labeler::Create({}, {scripted}, db->get());
  ASSERT_TRUE(labeler.ok()) << labeler.status().ToString();
  JobOptions options;
  options.job = "job1";
  options.in_flight = 3;
  options.progress_interval = std::chrono::seconds(0);
  const ImageLoader loader(nullptr);
  StatusOr<JobSummary> summary = RunLabelJob(*items, **labeler, **db, loader, options);
  ASSERT_TRUE(summary.ok()) << summary.status().ToString();
  EXPECT_EQ(summary->labelled, 5u);
  EXPECT_EQ(summary->not_run, 0u);
  EXPECT_TRUE(summary->stop_reason.empty());
  auto rows = (*db)->batch_labels().List("job1");
  ASSERT_TRUE(rows.ok());
  ASSERT_EQ(rows->size(), 5u);
  for (size_t i = 0; i < rows->size(); ++i) {
    const BatchLabelRow& row = (*rows)[i];
    EXPECT_EQ(row.item_key, (*items)[i].key);  // listed in item order
    EXPECT_EQ(row.status, BatchItemStatus::kLabelled);
    EXPECT_EQ(row.label, row.truth) << row.item_key;
    EXPECT_EQ(row.backend, "scripted");
  }
  summary = RunLabelJob(*items, **labeler, **db, loader, options);
  ASSERT_TRUE(summary.ok());
  EXPECT_EQ(summary->already_done, 5u);
  EXPECT_EQ(summary->finished(), 0u);
  EXPECT_NE(SummaryLine("batch", "job1", *summary).find("5 already done"), std::string::npos);
}

TEST(BatchJobTest, ResultsMadeWithOtherSettingsAreAskedAgain) {
  TempDir dir;
  WritePairs(dir.path(), "t", {{0, "1"}, {1, "1"}, {1, "2"}});
  PairFolderOptions folder;
  folder.dir = dir.path();
  folder.goal = "win";
  StatusOr<std::vector<BatchItem>> items = ReadPairFolder(folder);
  ASSERT_TRUE(items.ok());
  auto db = storage::Database::Open(dir.File("labeler.db"));
  ASSERT_TRUE(db.ok());
  JobOptions options;
  options.job = "job";
  options.progress_interval = std::chrono::seconds(0);
  const ImageLoader loader(nullptr);
  auto run = [&](const std::vector<BatchItem>& job_items, LabelerOptions labeler_options) {
    auto labeler = Labeler::Create(labeler_options, {BackendConfig()}, db->get());
    EXPECT_TRUE(labeler.ok());
    StatusOr<JobSummary> summary = RunLabelJob(job_items, **labeler, **db, loader, options);
    EXPECT_TRUE(summary.ok()) << summary.status().ToString();
    return summary.ok() ? *summary : JobSummary();
  };
  EXPECT_EQ(run(*items, {}).labelled, 3u);
  EXPECT_EQ(run(*items, {}).already_done, 3u);
  std::vector<BatchItem> other_goal = *items;
  other_goal[0].goal = "lose";
  JobSummary summary = run(other_goal, {});
  EXPECT_EQ(summary.stale, 1u);
  EXPECT_EQ(summary.labelled, 1u);
  LabelerOptions smaller;
  smaller.max_image_side = 256;
  summary = run(other_goal, smaller);
  EXPECT_EQ(summary.stale, 3u);
  EXPECT_NE(SummaryLine("batch", "job", summary).find("3 asked again"), std::string::npos);
}

TEST(BatchJobTest, BadImagesFailTheirItemOnlyAndAreRetried) {
  TempDir dir;
  WritePairs(dir.path(), "t", {{0, "1"}, {1, "1"}});
  WriteFile(dir.File("t/1/11.png"), std::string("\x89PNG\r\n\x1a\n", 8) + "garbage");
  PairFolderOptions folder;
  folder.dir = dir.path();
  folder.goal = "win";
  StatusOr<std::vector<BatchItem>> items = ReadPairFolder(folder);
  ASSERT_TRUE(items.ok());
  auto db = storage::Database::Open(dir.File("labeler.db"));
  ASSERT_TRUE(db.ok());
  auto labeler = Labeler::Create({}, {BackendConfig()}, db->get());
  ASSERT_TRUE(labeler.ok());
  JobOptions options;
  options.job = "job";
  options.progress_interval = std::chrono::seconds(0);
  const ImageLoader loader(nullptr);
  StatusOr<JobSummary> summary = RunLabelJob(*items, **labeler, **db, loader, options);
  ASSERT_TRUE(summary.ok());
  EXPECT_EQ(summary->labelled, 1u);
  EXPECT_EQ(summary->failed, 1u);
  auto row = (*db)->batch_labels().Get("job", "t/1/1");
  ASSERT_TRUE(row.ok() && row->has_value());
  EXPECT_EQ((*row)->status, BatchItemStatus::kFailed);
  EXPECT_NE((*row)->error.find("INVALID_ARGUMENT"), std::string::npos) << (*row)->error;
  WriteFile(dir.File("t/1/11.png"), Png(99));
  summary = RunLabelJob(*items, **labeler, **db, loader, options);
  ASSERT_TRUE(summary.ok());
  EXPECT_EQ(summary->retried, 1u);
  EXPECT_EQ(summary->labelled, 1u);
  EXPECT_EQ(summary->already_done, 1u);
}

}  // namespace
}  // namespace ar3l::labeler

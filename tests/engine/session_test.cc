// A session end to end on a real SQLite file: rewards, per-item errors, query sampling at the
// configured rate, labels -> training -> a new model version, restart, frozen sessions,
// checkpoint import, and inference that does not wait for training.
#include "services/reward/engine/session.h"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <deque>
#include <filesystem>
#include <fstream>
#include <opencv2/imgproc.hpp>
#include <set>
#include <string>
#include <thread>

#include "tests/support/crafted_checkpoints.h"
#include "tests/support/peak_memory.h"
#include "tests/support/synthetic_frames.h"

namespace ar3l::reward {
namespace {

namespace fs = std::filesystem;
using ar3l::testing::kRingPositions;

class SessionTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("ar3l-session-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    OpenDb();
    for (int p = 0; p < kRingPositions; ++p) {
      cv::Mat render = ar3l::testing::RenderRingWorld(p, 128);
      renders_.emplace_back(render.data, render.data + render.total() * 3);
    }
  }
  void TearDown() override {
    db_.reset();
    fs::remove_all(dir_);
  }
  void OpenDb() {
    auto db = storage::Database::Open((dir_ / "ar3l.db").string());
    ASSERT_TRUE(db.ok()) << db.status().ToString();
    db_ = std::move(*db);
  }

  SessionSettings Settings() {
    SessionSettings s;
    s.goal = "Keep moving clockwise around the ring.";
    s.rule.k = 1;
    s.model.seed = 3;
    s.replay_keep_fraction = 1.0;
    s.checkpoint_every_versions = 1;
    s.audit_fraction = 0;  // every label trains (label_efficiency_test.cc covers the audit set)
    return s;
  }

  std::unique_ptr<Session> Open(const SessionSettings& settings, bool create = true,
                                EngineLimits limits = {}) {
    if (create) {
      storage::Session row{"s1", settings.goal, settings.ToText()};
      EXPECT_TRUE(db_->sessions().Create(row, 1).ok());
    }
    auto session = Session::Open("s1", settings, db_.get(), limits, nullptr);
    EXPECT_TRUE(session.ok()) << session.status().ToString();
    return session.ok() ? std::move(*session) : nullptr;
  }

  ObservationView Obs(const std::string& env, uint64_t step, int position) {
    ObservationView obs;
    obs.env_id = env_names_.emplace_back(env);  // keep the string alive
    obs.episode_id = "ep";
    obs.step = step;
    obs.frame = {ImageEncoding::kRawRgb8, renders_[position].data(), renders_[position].size(), 128,
                 128};
    obs.ground_truth = position;
    return obs;
  }

  // Steps `envs` envs clockwise for `steps` steps, in batches of one step of every env.
  void Run(Session& session, int envs, int steps, int start_step = 0) {
    for (int t = start_step; t < start_step + steps; ++t) {
      std::vector<ObservationView> batch;
      for (int e = 0; e < envs; ++e)
        batch.push_back(Obs("env" + std::to_string(e), t, (t + e) % kRingPositions));
      for (const auto& r : session.ComputeRewards(batch))
        ASSERT_TRUE(r.ok()) << r.status().ToString();
      env_names_.clear();
    }
  }

  // Scripted teacher: labels every pending query from its ground truths (clockwise-ahead).
  int LabelPending(Session& session) {
    auto leased = db_->queries().Lease({std::string("s1"), 1000, 60000, "test"}, 2);
    EXPECT_TRUE(leased.ok());
    std::vector<storage::QueryLabel> labels;
    for (const auto& q : *leased) {
      const int a = static_cast<int>(*q.first.frame.ground_truth);
      const int b = static_cast<int>(*q.second.frame.ground_truth);
      storage::QueryLabel label;
      label.query_id = q.query.id;
      label.record.label = ar3l::testing::RingWorldLabel(a, b);
      label.record.source_backend = "scripted";
      labels.push_back(label);
    }
    EXPECT_TRUE(db_->labels().InsertForQueries(labels, 3).ok());
    session.NotifyLabels();
    return static_cast<int>(labels.size());
  }

  fs::path dir_;
  std::unique_ptr<storage::Database> db_;
  std::vector<std::vector<uint8_t>> renders_;
  std::deque<std::string> env_names_;
};

template <typename Predicate>
bool WaitFor(Predicate done, int seconds = 20) {
  for (int i = 0; i < seconds * 20; ++i) {
    if (done()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  return done();
}

TEST_F(SessionTest, RewardsWithPerItemErrors) {
  auto session = Open(Settings());
  std::vector<uint8_t> short_frame(10);
  std::vector<ObservationView> batch = {Obs("a", 0, 0), Obs("a", 1, 1), Obs("b", 0, 2)};
  ObservationView bad = Obs("c", 0, 0);
  bad.frame.data = short_frame.data();
  bad.frame.size = short_frame.size();
  batch.insert(batch.begin() + 1, bad);
  ObservationView no_env = Obs("", 0, 0);
  batch.push_back(no_env);
  const auto results = session->ComputeRewards(batch);
  ASSERT_EQ(results.size(), 5u);
  ASSERT_TRUE(results[0].ok());
  EXPECT_EQ(results[0]->relative, 0.0f);  // t = 0
  EXPECT_FLOAT_EQ(results[0]->dual, 0.5f * results[0]->absolute);
  EXPECT_EQ(results[0]->model_version, 0u);
  EXPECT_EQ(results[1].status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(results[1].status().message().rfind("frame: raw frame", 0), 0u)
      << results[1].status().message();
  EXPECT_TRUE(results[2].ok());
  EXPECT_TRUE(results[3].ok());
  EXPECT_EQ(results[4].status().message().rfind("env_id:", 0), 0u);
  EXPECT_EQ(session->counters().frames, 3u);
  EXPECT_EQ(session->counters().frame_errors, 2u);
  // Going backwards within an episode is a per-item error too.
  auto back = session->ComputeRewards({Obs("a", 0, 5), Obs("a", 2, 5), Obs("a", 1, 5)});
  EXPECT_TRUE(back[0].ok() && back[1].ok());
  EXPECT_EQ(back[2].status().code(), StatusCode::kInvalidArgument);
}

// Frames reach the encoders as RGB8 (a raw frame at the model size without a copy, the others
// decoded and resized) and are converted in one batch: each must get the reward it gets alone,
// whatever its encoding and wherever it sits among rejected frames.
TEST_F(SessionTest, EveryEncodingInOneBatchGetsItsOwnReward) {
  auto session = Open(Settings());
  cv::Mat small;
  cv::resize(ar3l::testing::RenderRingWorld(3, 128), small, cv::Size(84, 84), 0, 0, cv::INTER_AREA);
  const std::vector<uint8_t> raw84(small.data, small.data + small.total() * 3);
  auto png = EncodeRgb(ar3l::testing::RenderRingWorld(5, 128), ImageEncoding::kPng);
  ASSERT_TRUE(png.ok()) << png.status().ToString();
  const std::vector<uint8_t> short_frame(10);
  auto frames = [&](const std::string& suffix) {
    std::vector<ObservationView> batch = {Obs("raw84" + suffix, 0, 0), Obs("bad" + suffix, 0, 0),
                                          Obs("png" + suffix, 0, 0), Obs("raw128" + suffix, 0, 7)};
    batch[0].frame = {ImageEncoding::kRawRgb8, raw84.data(), raw84.size(), 84, 84};
    batch[1].frame.data = short_frame.data();
    batch[1].frame.size = short_frame.size();
    batch[2].frame = {ImageEncoding::kPng, reinterpret_cast<const uint8_t*>(png->data()),
                      png->size(), 0, 0};
    return batch;
  };
  const auto together = session->ComputeRewards(frames(""));
  ASSERT_EQ(together.size(), 4u);
  EXPECT_FALSE(together[1].ok());
  const std::vector<ObservationView> alone = frames("-alone");
  for (size_t i : {0u, 2u, 3u}) {
    ASSERT_TRUE(together[i].ok()) << i << ": " << together[i].status().ToString();
    const auto single = session->ComputeRewards({alone[i]});
    ASSERT_TRUE(single[0].ok()) << single[0].status().ToString();
    EXPECT_EQ(together[i]->absolute, single[0]->absolute) << i;
  }
  // Three different frames: three different scores (the test would pass on a constant model).
  EXPECT_NE(together[0]->absolute, together[2]->absolute);
  EXPECT_NE(together[2]->absolute, together[3]->absolute);
}

TEST_F(SessionTest, QueriesAtTheRateLabelsTrainAndTheStateSurvivesARestart) {
  SessionSettings settings = Settings();
  auto session = Open(settings);
  Run(*session, 4, 500);  // 2000 env steps -> 100 queries at 50 per 1000
  ASSERT_TRUE(WaitFor([&] { return session->counters().queries_sampled >= 100; }));
  auto counts = db_->queries().CountByStatus("s1");
  ASSERT_TRUE(counts.ok());
  EXPECT_EQ(counts->pending, 100);
  EXPECT_EQ(session->models()->version(), 0u);  // no labels yet: no training

  const int labelled = LabelPending(*session);
  EXPECT_EQ(labelled, 100);
  std::vector<ObservationView> probe = {Obs("probe", 0, 0), Obs("probe", 1, 1)};
  const auto before = session->ComputeRewards(probe);
  env_names_.clear();
  Run(*session, 4, 250, 500);  // steps that owe updates now that labels exist
  ASSERT_TRUE(WaitFor([&] { return session->models()->version() >= 2; }));
  EXPECT_EQ(session->counters().labels_loaded, 100u);
  const auto after = session->ComputeRewards({Obs("probe2", 0, 0)});
  EXPECT_GT(after[0]->model_version, 0u);
  EXPECT_NE(after[0]->absolute, before[0]->absolute);

  ASSERT_TRUE(session->Shutdown().ok());
  const uint64_t version = session->models()->version();
  const auto last = session->ComputeRewards({Obs("probe3", 0, 4)});
  session.reset();
  db_.reset();
  OpenDb();
  auto restored = Open(settings, /*create=*/false);
  EXPECT_EQ(restored->models()->version(), version);
  EXPECT_EQ(restored->counters().labels_loaded, 100u);
  const auto again = restored->ComputeRewards({Obs("probe3", 0, 4)});
  EXPECT_EQ(again[0]->absolute, last[0]->absolute);
  auto after_restart = db_->queries().CountByStatus("s1");
  EXPECT_EQ(after_restart->labelled, 100);
}

TEST_F(SessionTest, UpdatesBeyondTheBacklogAreCountedAsDropped) {
  SessionSettings settings = Settings();
  settings.updates_per_1000_steps = 1000;  // one update per env step: more than the CPU runs
  EngineLimits limits;
  limits.max_update_backlog = 5;
  auto session = Open(settings, true, limits);
  Run(*session, 4, 250);
  ASSERT_TRUE(WaitFor([&] { return session->counters().queries_sampled >= 50; }));
  LabelPending(*session);
  ASSERT_TRUE(WaitFor([&] { return session->counters().labels_loaded >= 50; }));
  const uint64_t before = session->counters().train_updates;
  Run(*session, 4, 250, 250);  // 1000 more steps owe 1000 updates
  // Every owed update is run, dropped, or (at most the backlog) still waiting.
  auto accounted = [&] {
    const SessionCounters c = session->counters();
    return c.train_updates - before + c.train_updates_dropped;
  };
  ASSERT_TRUE(WaitFor([&] { return accounted() >= 1000 - limits.max_update_backlog; }))
      << accounted();
  EXPECT_LE(accounted(), 1000u);
  EXPECT_GT(session->counters().train_updates_dropped, 0u);
}

// A background round stops between two updates when Shutdown is asked for, so a long one
// does not hold up the server's shutdown; what it ran is in the final checkpoint.
TEST_F(SessionTest, ShutdownStopsALongBackgroundRoundAndCheckpointsIt) {
  SessionSettings settings = Settings();
  settings.updates_per_1000_steps = 1000;  // one update per env step
  EngineLimits limits;
  limits.max_train_updates_per_round = 100000;  // rounds as long as the debt
  limits.max_update_backlog = 100000;
  auto session = Open(settings, true, limits);
  Run(*session, 4, 250);  // updates lapse: no labels yet
  ASSERT_TRUE(WaitFor([&] { return session->counters().queries_sampled >= 50; }));
  LabelPending(*session);
  ASSERT_TRUE(WaitFor([&] { return session->counters().labels_loaded >= 50; }));
  Run(*session, 4, 125, 250);  // 500 steps owe 500 updates: tens of seconds of training
  std::this_thread::sleep_for(std::chrono::seconds(1));
  const auto start = std::chrono::steady_clock::now();
  ASSERT_TRUE(session->Shutdown().ok());
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  std::printf("Shutdown during a background round: %.2f s, %llu updates run\n", seconds,
              static_cast<unsigned long long>(session->counters().train_updates));
  EXPECT_LT(seconds, 3.0);
  EXPECT_LT(session->counters().train_updates, 500u);
  auto checkpoint = db_->checkpoints().LoadLatest("s1");
  ASSERT_TRUE(checkpoint.ok()) << checkpoint.status().ToString();
  EXPECT_EQ(static_cast<uint64_t>(checkpoint->version), session->models()->version());
  EXPECT_GT(session->models()->version(), 0u);
}

// TrainNow stops between updates when asked: the updates run are published and checkpointed,
// and the result is CANCELLED saying how far it got.
TEST_F(SessionTest, TrainNowStoppedEarlyKeepsTheUpdatesRun) {
  SessionSettings settings = Settings();
  settings.updates_per_1000_steps = 0;  // only TrainNow trains
  auto session = Open(settings);
  Run(*session, 4, 250);
  ASSERT_TRUE(WaitFor([&] { return session->counters().queries_sampled >= 50; }));
  LabelPending(*session);
  int asked = 0;
  auto stopped = session->TrainNow(1000, [&] { return ++asked > 4; });
  EXPECT_EQ(stopped.status().code(), StatusCode::kCancelled);
  EXPECT_EQ(stopped.status().message(),
            "Train stopped after 4 of 1000 updates (model version 1, checkpointed)");
  EXPECT_EQ(asked, 5);
  EXPECT_EQ(session->models()->version(), 1u);
  EXPECT_EQ(session->models()->metrics().updates, 4u);
  EXPECT_EQ(session->counters().train_updates, 4u);
  auto checkpoint = db_->checkpoints().LoadLatest("s1");
  ASSERT_TRUE(checkpoint.ok()) << checkpoint.status().ToString();
  EXPECT_EQ(checkpoint->version, 1);
  // Stopped before the first update: nothing new to publish.
  auto none = session->TrainNow(5, [] { return true; });
  EXPECT_EQ(none.status().message(),
            "Train stopped after 0 of 5 updates (model version 1, checkpointed)");
  EXPECT_EQ(session->models()->version(), 1u);
  EXPECT_TRUE(session->TrainNow(2, [] { return false; }).ok());
  EXPECT_EQ(session->models()->metrics().updates, 6u);
}

TEST_F(SessionTest, FrozenSessionsOnlyInfer) {
  SessionSettings settings = Settings();
  settings.frozen = true;
  auto session = Open(settings);
  Run(*session, 2, 200);
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  EXPECT_EQ(session->counters().queries_sampled, 0u);
  EXPECT_EQ(session->TrainNow(5).status().code(), StatusCode::kFailedPrecondition);
}

// The names of this process's threads, as top and perf show them, with repeats.
std::multiset<std::string> ThreadNames() {
  std::multiset<std::string> names;
  for (const auto& task : std::filesystem::directory_iterator("/proc/self/task")) {
    std::ifstream comm(task.path() / "comm");
    std::string name;
    if (std::getline(comm, name)) names.insert(name);
  }
  return names;
}

TEST_F(SessionTest, EachSessionNamesItsInferenceAndTrainingThreads) {
  const std::multiset<std::string> before = ThreadNames();
  auto session = Open(Settings());
  const std::multiset<std::string> with = ThreadNames();
  EXPECT_EQ(with.count("ar3l-infer"), before.count("ar3l-infer") + 1);
  EXPECT_EQ(with.count("ar3l-train"), before.count("ar3l-train") + 1);
  session.reset();
  EXPECT_EQ(ThreadNames().count("ar3l-infer"), before.count("ar3l-infer"));
}

TEST_F(SessionTest, TrainNowNeedsLabels) {
  auto session = Open(Settings());
  EXPECT_EQ(session->TrainNow(5).status().code(), StatusCode::kFailedPrecondition);
  EXPECT_EQ(session->TrainNow(0).status().code(), StatusCode::kInvalidArgument);
}

TEST_F(SessionTest, ImportValidatesAndVersionsMoveForward) {
  auto session = Open(Settings());
  EXPECT_EQ(session->ImportCheckpoint("garbage").status().code(), StatusCode::kInvalidArgument);
  SessionSettings other = Settings();
  other.model.ensemble_size = 2;
  auto foreign = RewardModels::Create(other.model);
  EXPECT_EQ(session->ImportCheckpoint(*(*foreign)->Serialize()).status().code(),
            StatusCode::kInvalidArgument);
  auto exported = session->ExportCheckpoint();
  ASSERT_TRUE(exported.ok());
  auto version = session->ImportCheckpoint(*exported);
  ASSERT_TRUE(version.ok()) << version.status().ToString();
  EXPECT_EQ(*version, 1u);
  EXPECT_EQ(session->models()->version(), 1u);
}

// A newest checkpoint that does not load (here: garbage in a valid envelope) makes Open fail
// with DATA_LOSS in one line. The session it gives up on used to crash in its destructor
// (Shutdown checkpointed models that Restore never made): SIGSEGV, and so did the server.
TEST_F(SessionTest, AnUnreadableStoredCheckpointFailsOpenWithDataLoss) {
  const SessionSettings settings = Settings();
  ASSERT_TRUE(Open(settings)->Shutdown().ok());
  const std::string garbage = ar3l::testing::WrapCheckpoint(std::string(4096, 'Z'));
  ASSERT_TRUE(db_->checkpoints().Save("s1", 7, garbage, "{}", 0).ok());
  auto reopened = Session::Open("s1", settings, db_.get(), {}, nullptr);
  ASSERT_FALSE(reopened.ok());
  EXPECT_EQ(reopened.status().code(), StatusCode::kDataLoss);
  EXPECT_EQ(reopened.status().message().rfind(
                "session s1: newest checkpoint (version 7) does not load: checkpoint: ", 0),
            0u)
      << reopened.status().message();
  EXPECT_EQ(reopened.status().message().find('\n'), std::string::npos)
      << reopened.status().message();
}

// The restore path bounds what a stored checkpoint may allocate like ImportCheckpoint does: a
// crafted newest checkpoint (a 1 MiB deflated tensor record declaring 1 GiB, which LibTorch
// allocated and inflated before loading it) leaves the session unavailable, DATA_LOSS in one line,
// with the process's peak memory barely moved.
TEST_F(SessionTest, ACraftedStoredCheckpointIsRefusedWithoutAllocatingIt) {
  const SessionSettings settings = Settings();
  auto session = Open(settings);
  auto exported = session->ExportCheckpoint();
  ASSERT_TRUE(exported.ok());
  ASSERT_TRUE(session->Shutdown().ok());
  session.reset();
  auto records = ar3l::testing::ReadZip(ar3l::testing::CheckpointPayload(*exported));
  ar3l::testing::ZipRecord* tensor = ar3l::testing::FindRecord(records, "archive/data/0");
  ASSERT_NE(tensor, nullptr);
  *tensor = ar3l::testing::DeflatedZeros(tensor->name, int64_t{1} << 30);
  const std::string crafted = ar3l::testing::WrapCheckpoint(ar3l::testing::WriteZip(records));
  ASSERT_TRUE(db_->checkpoints().Save("s1", 99, crafted, "{}", 0).ok());

  ASSERT_TRUE(ar3l::testing::ResetPeakResident());
  const int64_t before = ar3l::testing::PeakResidentBytes();
  auto reopened = Session::Open("s1", settings, db_.get(), {}, nullptr);
  EXPECT_LT(ar3l::testing::PeakResidentBytes() - before, int64_t{100} << 20);
  ASSERT_FALSE(reopened.ok());
  const Status& status = reopened.status();
  EXPECT_EQ(status.code(), StatusCode::kDataLoss) << status.ToString();
  EXPECT_EQ(status.message().rfind("session s1: newest checkpoint (version 99) does not load: "
                                   "checkpoint: record 'data/0' declares 1073741824 bytes",
                                   0),
            0u)
      << status.message();
  EXPECT_EQ(status.message().find('\n'), std::string::npos) << status.message();
}

// Callers with two requests in flight each, on a compute pool, so that encoder passes
// overlap: every env's steps still reach its ring in order, and every reward is the one the
// same steps get one request at a time.
TEST_F(SessionTest, OverlappingPassesKeepEachEnvsStepsInOrder) {
  SessionSettings settings = Settings();
  settings.frozen = true;  // the same models throughout
  settings.rule.k = 2;
  constexpr int kCallers = 3, kEnvs = 4, kSteps = 24;
  std::vector<std::vector<std::string>> names(kCallers);
  for (int c = 0; c < kCallers; ++c) {
    for (int e = 0; e < kEnvs; ++e)
      names[c].push_back("c" + std::to_string(c) + "e" + std::to_string(e));
  }
  auto step = [&](int c, int t) {
    std::vector<ObservationView> batch;
    for (int e = 0; e < kEnvs; ++e) {
      const int position = (t * (c + 1) + e) % kRingPositions;
      ObservationView obs;
      obs.env_id = names[c][e];
      obs.episode_id = "ep";
      obs.step = static_cast<uint64_t>(t);
      obs.frame = {ImageEncoding::kRawRgb8, renders_[position].data(), renders_[position].size(),
                   128, 128};
      batch.push_back(obs);
    }
    return batch;
  };
  using Rewards = std::vector<std::vector<std::vector<StatusOr<RewardValues>>>>;  // [c][t][e]

  ComputePool pool(2);
  EngineLimits limits;
  limits.compute_pool = &pool;
  auto overlapped = Open(settings, true, limits);
  Rewards got(kCallers, std::vector<std::vector<StatusOr<RewardValues>>>(kSteps));
  std::vector<std::thread> callers;
  for (int c = 0; c < kCallers; ++c) {
    callers.emplace_back([&, c] {
      std::deque<std::pair<std::unique_ptr<std::vector<ObservationView>>,
                           std::unique_ptr<Session::Pending>>>
          in_flight;
      int collected = 0;
      auto collect_oldest = [&] {
        got[c][collected++] = overlapped->Collect(std::move(in_flight.front().second));
        in_flight.pop_front();
      };
      for (int t = 0; t < kSteps; ++t) {
        auto batch = std::make_unique<std::vector<ObservationView>>(step(c, t));
        auto pending = overlapped->Submit(*batch);
        in_flight.emplace_back(std::move(batch), std::move(pending));
        if (in_flight.size() == 2) collect_oldest();
      }
      while (!in_flight.empty()) collect_oldest();
    });
  }
  for (auto& caller : callers) caller.join();

  storage::Session row{"s2", settings.goal, settings.ToText()};
  ASSERT_TRUE(db_->sessions().Create(row, 1).ok());
  auto one_at_a_time = Session::Open("s2", settings, db_.get(), EngineLimits{}, nullptr);
  ASSERT_TRUE(one_at_a_time.ok()) << one_at_a_time.status().ToString();
  for (int c = 0; c < kCallers; ++c) {
    for (int t = 0; t < kSteps; ++t) {
      const auto expected = (*one_at_a_time)->ComputeRewards(step(c, t));
      ASSERT_EQ(got[c][t].size(), expected.size());
      for (int e = 0; e < kEnvs; ++e) {
        ASSERT_TRUE(got[c][t][e].ok()) << got[c][t][e].status().ToString();
        ASSERT_TRUE(expected[e].ok()) << expected[e].status().ToString();
        EXPECT_EQ(got[c][t][e]->absolute, expected[e]->absolute) << c << " " << t << " " << e;
        EXPECT_NEAR(got[c][t][e]->relative, expected[e]->relative, 1e-6)
            << c << " " << t << " " << e;
      }
    }
  }
  // A step applied out of order would have come back as an error ("step N ... is before its
  // newest step"), which the ok() checks above catch.
}

TEST_F(SessionTest, InferenceDoesNotWaitForTraining) {
  auto session = Open(Settings());
  Run(*session, 4, 250);
  ASSERT_TRUE(WaitFor([&] { return session->counters().queries_sampled >= 50; }));
  LabelPending(*session);
  std::atomic<bool> training{true};
  std::thread trainer([&] {
    EXPECT_TRUE(session->TrainNow(150).ok());
    training = false;
  });
  int served_while_training = 0;
  for (int t = 0; t < 2000 && training; ++t) {
    auto r = session->ComputeRewards({Obs("live", static_cast<uint64_t>(t), t % kRingPositions)});
    env_names_.clear();
    ASSERT_TRUE(r[0].ok());
    if (training) ++served_while_training;
  }
  trainer.join();
  std::printf("reward calls served while a 150-update training ran: %d\n", served_while_training);
  EXPECT_GT(served_while_training, 10);
}

}  // namespace
}  // namespace ar3l::reward

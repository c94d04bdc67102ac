// Issue 16 on a real SQLite file: the active query strategies (deterministic per seed, each
// query recording how it was chosen), the audit set (stable, never trained on), and the
// promotion gate (refuses a snapshot that got worse on the audit set, where an ungated session
// publishes it).
#include <gtest/gtest.h>

#include <chrono>
#include <filesystem>
#include <string>
#include <thread>
#include <tuple>
#include <vector>

#include "services/reward/engine/online_trainer.h"
#include "services/reward/engine/query_sampler.h"
#include "services/reward/engine/session.h"
#include "tests/support/synthetic_frames.h"

namespace ar3l::reward {
namespace {

namespace fs = std::filesystem;

class LabelEfficiencyTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("ar3l-label-efficiency-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    for (int p = 0; p < ar3l::testing::kRingPositions; ++p) {
      cv::Mat render = ar3l::testing::RenderRingWorld(p, 128);
      renders_.emplace_back(render.data, render.data + render.total() * 3);
    }
  }
  void TearDown() override {
    dbs_.clear();
    fs::remove_all(dir_);
  }

  storage::Database* NewDb(const std::string& name) {
    auto db = storage::Database::Open((dir_ / (name + ".db")).string());
    EXPECT_TRUE(db.ok()) << db.status().ToString();
    dbs_.push_back(std::move(*db));
    return dbs_.back().get();
  }

  static SessionSettings Settings() {
    SessionSettings s;
    s.goal = "Keep moving clockwise around the ring.";
    s.rule.k = 1;
    s.model.seed = 11;
    s.model.input_width = s.model.input_height = 48;
    s.model.ensemble_size = 2;  // small and quick: what is tested is which labels train
    s.model.batch_size = 16;
    s.model.learning_rate = 3e-3;
    s.replay_keep_fraction = 1.0;
    s.query_image_max_side = 64;
    s.pairs_per_1000_steps = 0;  // the tests ask for queries and training themselves
    s.updates_per_1000_steps = 0;
    return s;
  }

  ObservationView Obs(uint64_t step, int position) {
    ObservationView obs;
    obs.env_id = "env";
    obs.episode_id = "ep";
    obs.step = step;
    obs.frame = {ImageEncoding::kRawRgb8, renders_[position].data(), renders_[position].size(),
                 128, 128};
    obs.ground_truth = position;
    return obs;
  }

  storage::Frame RawFrame(int position) {
    storage::Frame f;
    f.env_id = "env";
    f.episode_id = "ep";
    f.step = position;
    f.encoding = storage::ImageEncoding::kRaw;
    f.width = f.height = 128;
    f.data.assign(renders_[position].begin(), renders_[position].end());
    f.ground_truth = position;
    return f;
  }

  // Stores inline labels number first_id, first_id + 1, ... (label ids in a fresh database
  // count from 1) over the pairs (a, a + 1), a = 0..5: frames on one side of the ring, so one
  // score per frame can order them all. `label_of(id)` is each one's label.
  template <typename LabelOf>
  void AddLabels(storage::Database* db, const std::string& session, int64_t first_id, int count,
                 LabelOf label_of) {
    std::vector<storage::InlineLabel> labels;
    for (int i = 0; i < count; ++i) {
      const int a = i % 6;
      storage::InlineLabel label{session, RawFrame(a), RawFrame(a + 1), {}};
      label.record.label = label_of(first_id + i);
      label.record.source_backend = "scripted";
      labels.push_back(std::move(label));
    }
    auto outcomes = db->labels().InsertInlineBatch(labels, 5);
    ASSERT_TRUE(outcomes.ok()) << outcomes.status().ToString();
    for (size_t i = 0; i < outcomes->size(); ++i) {
      ASSERT_EQ((*outcomes)[i].kind, storage::LabelOutcome::Kind::kAccepted);
      ASSERT_EQ((*outcomes)[i].label_id, first_id + int64_t(i));  // the ids label_of was told
    }
  }

  std::unique_ptr<Session> Open(storage::Database* db, const std::string& id,
                                const SessionSettings& settings) {
    EXPECT_TRUE(db->sessions().Create({id, settings.goal, settings.ToText()}, 1).ok());
    auto session = Session::Open(id, settings, db, {}, nullptr);
    EXPECT_TRUE(session.ok()) << session.status().ToString();
    return session.ok() ? std::move(*session) : nullptr;
  }

  static bool InAudit(int64_t label_id, const SessionSettings& s) {
    storage::TrainingLabelRef ref;
    ref.label_id = label_id;
    return AuditSet::Holds(ref, s.model.seed, s.audit_fraction);
  }

  fs::path dir_;
  std::vector<std::unique_ptr<storage::Database>> dbs_;
  std::vector<std::vector<uint8_t>> renders_;
};

// What a sampler wrote: per query its frames' ground truths, strategy and score.
using Written = std::vector<std::tuple<double, double, std::string, std::optional<double>>>;

TEST_F(LabelEfficiencyTest, ActiveStrategiesAreDeterministicPerSeedAndRecordTheirChoice) {
  auto run = [&](const std::string& name, QueryStrategy strategy, double uniform_share) {
    SessionSettings settings = Settings();
    settings.query_strategy = strategy;
    settings.query_uniform_share = uniform_share;
    storage::Database* db = NewDb(name);
    EXPECT_TRUE(db->sessions().Create({"s1", settings.goal, settings.ToText()}, 1).ok());
    ModelSnapshot models;
    auto fresh = RewardModels::Create(settings.model);
    EXPECT_TRUE(fresh.ok()) << fresh.status().ToString();
    models.Publish(std::shared_ptr<const RewardModels>(std::move(*fresh)));
    auto sampler = NewReplayQuerySampler("s1", settings, db, DecodeLimits{},
                                         [] { return int64_t{1000}; }, &models, nullptr);
    for (int t = 0; t < ar3l::testing::kRingPositions; ++t) sampler->Admit(Obs(t, t), {}, nullptr);
    EXPECT_TRUE(sampler->SampleQueries(4).ok());
    SessionCounters c;
    sampler->AddCounters(&c);
    auto leased = db->queries().Lease({std::string("s1"), 100, 60000, "test"}, 2);
    EXPECT_TRUE(leased.ok());
    Written written;
    for (const auto& q : *leased) {
      written.emplace_back(*q.first.frame.ground_truth, *q.second.frame.ground_truth,
                           q.query.selection.strategy, q.query.selection.score);
    }
    return std::make_pair(written, c);
  };

  auto [first, counters] = run("a", QueryStrategy::kDisagreement, 0.0);
  ASSERT_EQ(first.size(), 4u);
  EXPECT_EQ(counters.queries_sampled, 4u);
  EXPECT_EQ(counters.queries_sampled_active, 4u);
  EXPECT_EQ(counters.query_candidates_scored, 40u);  // 10 candidates per query
  EXPECT_GT(counters.query_scoring_seconds, 0.0);
  for (size_t i = 0; i < first.size(); ++i) {
    EXPECT_EQ(std::get<2>(first[i]), "disagreement");
    ASSERT_TRUE(std::get<3>(first[i]).has_value());
    if (i > 0) {
      EXPECT_GE(*std::get<3>(first[i - 1]), *std::get<3>(first[i]));  // best first
    }
  }
  EXPECT_EQ(run("b", QueryStrategy::kDisagreement, 0.0).first, first);  // same seed, same pairs

  auto [entropy, entropy_counters] = run("c", QueryStrategy::kEntropy, 0.0);
  ASSERT_EQ(entropy.size(), 4u);
  for (const auto& q : entropy) EXPECT_EQ(std::get<2>(q), "entropy");

  auto [uniform, uniform_counters] = run("d", QueryStrategy::kDisagreement, 1.0);
  ASSERT_EQ(uniform.size(), 4u);
  EXPECT_EQ(uniform_counters.queries_sampled_active, 0u);
  EXPECT_EQ(uniform_counters.query_candidates_scored, 0u);
  for (const auto& q : uniform) {
    EXPECT_EQ(std::get<2>(q), "uniform");
    EXPECT_FALSE(std::get<3>(q).has_value());
  }
}

// Through a session, the sampler scores candidates from the model-size frames the encoders
// saw when rewarding them (no decoding of the stored PNGs).
TEST_F(LabelEfficiencyTest, ASessionSamplesActivelyFromTheFramesItRewarded) {
  SessionSettings settings = Settings();
  settings.query_strategy = QueryStrategy::kDisagreement;
  settings.query_uniform_share = 0;
  settings.pairs_per_1000_steps = 200;
  storage::Database* db = NewDb("session");
  auto session = Open(db, "s1", settings);
  ASSERT_NE(session, nullptr);
  for (int t = 0; t < 60; ++t) {
    for (const auto& r : session->ComputeRewards({Obs(t, t % ar3l::testing::kRingPositions)})) {
      ASSERT_TRUE(r.ok()) << r.status().ToString();
    }
  }
  SessionCounters c;
  for (int i = 0; i < 400; ++i) {  // the worker samples every 50 ms
    c = session->counters();
    if (c.queries_sampled >= 12) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_EQ(c.queries_sampled, 12u);  // 60 steps at 200 per 1000
  EXPECT_EQ(c.queries_sampled_active, 12u);
  EXPECT_GE(c.query_candidates_scored, 100u);
  auto leased = db->queries().Lease({std::string("s1"), 100, 60000, "test"}, 2);
  ASSERT_TRUE(leased.ok());
  for (const auto& q : *leased) {
    EXPECT_EQ(q.query.selection.strategy, "disagreement");
    EXPECT_NE(q.first.frame.data, q.second.frame.data);
  }
}

TEST_F(LabelEfficiencyTest, TheAuditSetIsAStableShareOfLabels) {
  int held = 0, held_other_seed = 0, inline_and_query_differ = 0;
  for (int64_t id = 1; id <= 20000; ++id) {
    storage::TrainingLabelRef by_label;
    by_label.label_id = id;
    storage::TrainingLabelRef by_query = by_label;
    by_query.query_id = id;
    const bool holds = AuditSet::Holds(by_label, 7, 0.1);
    EXPECT_EQ(holds, AuditSet::Holds(by_label, 7, 0.1));  // the same answer every time
    held += holds;
    held_other_seed += AuditSet::Holds(by_label, 8, 0.1);
    inline_and_query_differ += holds != AuditSet::Holds(by_query, 7, 0.1);
    EXPECT_FALSE(AuditSet::Holds(by_label, 7, 0.0));
  }
  EXPECT_NEAR(held / 20000.0, 0.1, 0.01);
  EXPECT_NEAR(held_other_seed / 20000.0, 0.1, 0.01);
  EXPECT_GT(inline_and_query_differ, 1000);  // the query id, not the label id, decides
}

// The audit labels here contradict the training labels on the same frame pairs: had any of
// them been trained on, the models could not fit their training set, and they could not
// score near 0 on the audit set.
TEST_F(LabelEfficiencyTest, AuditLabelsAreNeverTrainedOn) {
  SessionSettings settings = Settings();
  settings.audit_fraction = 0.5;
  storage::Database* db = NewDb("audit");
  auto session = Open(db, "s1", settings);
  ASSERT_NE(session, nullptr);
  AddLabels(db, "s1", 1, 48, [&](int64_t id) { return InAudit(id, settings) ? 0 : 1; });
  ASSERT_TRUE(session->TrainNow(150).ok());
  auto settled = session->TrainNow(30);  // means over converged updates only
  ASSERT_TRUE(settled.ok()) << settled.status().ToString();
  const SessionCounters c = session->counters();
  EXPECT_EQ(c.labels_audit + c.labels_loaded, 48u);
  EXPECT_GT(c.labels_audit, 12u);
  EXPECT_LT(c.labels_audit, 36u);
  EXPECT_EQ(settled->labels_used, c.labels_loaded);
  // Trained on a mix of both, the models would sit near 0.5 on each.
  EXPECT_GT(settled->absolute_accuracy, 0.85);
  EXPECT_GT(settled->relative_accuracy, 0.85);
  EXPECT_EQ(settled->audit_pairs, c.labels_audit);
  // Trained on the training labels only, they get the audit labels wrong (the absolute model
  // learns the ordering more slowly: it is judged against its own training accuracy).
  EXPECT_LT(settled->audit_relative_accuracy, 0.25);
  EXPECT_LT(settled->audit_absolute_accuracy, settled->absolute_accuracy - 0.3);
  // Ground truth rides with the frames: every training label agrees with it, no audit one.
  EXPECT_EQ(c.labels_with_ground_truth, 48u);
  EXPECT_EQ(c.labels_agreeing_ground_truth, c.labels_loaded);
}

// A teacher that turns adversarial: the later training labels are inverted (the audit labels
// stay right). The gated session keeps serving the good snapshot; the ungated one publishes
// the worse one.
TEST_F(LabelEfficiencyTest, TheGateRefusesAWorseSnapshotAndAcceptsABetterOne) {
  SessionSettings gated_settings = Settings();
  gated_settings.audit_fraction = 0.4;
  gated_settings.promotion_gate = true;
  SessionSettings open_settings = gated_settings;
  open_settings.promotion_gate = false;
  storage::Database* gated_db = NewDb("gated");
  storage::Database* open_db = NewDb("open");
  auto gated = Open(gated_db, "s1", gated_settings);
  auto open = Open(open_db, "s1", open_settings);
  ASSERT_NE(gated, nullptr);
  ASSERT_NE(open, nullptr);
  for (storage::Database* db : {gated_db, open_db}) {
    AddLabels(db, "s1", 1, 60, [](int64_t) { return 1; });
  }
  ASSERT_TRUE(gated->TrainNow(100).ok());
  ASSERT_TRUE(open->TrainNow(100).ok());
  SessionCounters c = gated->counters();
  ASSERT_GE(c.labels_audit, OnlineTrainer::kGateMinAuditPairs);
  EXPECT_EQ(c.snapshots_promoted, 1u);  // better than the untrained models: accepted
  EXPECT_EQ(c.snapshots_refused, 0u);
  const uint64_t good_version = gated->models()->version();
  const TrainingMetrics good = gated->models()->metrics();
  EXPECT_GT(good_version, 0u);
  EXPECT_GT(good.audit_relative_accuracy, 0.9);

  for (storage::Database* db : {gated_db, open_db}) {
    AddLabels(db, "s1", 61, 120,
              [&](int64_t id) { return InAudit(id, gated_settings) ? 1 : 0; });
  }
  ASSERT_TRUE(gated->TrainNow(150).ok());
  ASSERT_TRUE(open->TrainNow(150).ok());
  c = gated->counters();
  EXPECT_EQ(c.snapshots_refused, 1u);
  EXPECT_EQ(gated->models()->version(), good_version);  // still serving the good one
  EXPECT_EQ(gated->models()->metrics().audit_absolute_accuracy, good.audit_absolute_accuracy);
  const TrainingMetrics ungated = open->models()->metrics();
  EXPECT_GT(open->models()->version(), good_version);
  EXPECT_LT(ungated.audit_relative_accuracy, good.audit_relative_accuracy - 0.3);
  EXPECT_EQ(open->counters().snapshots_promoted + open->counters().snapshots_refused, 0u);
}

}  // namespace
}  // namespace ar3l::reward

// Relabelling against live inference on a real session: equal version gives the same rewards
// (episode starts, t < k, gaps, repeats, joins mid-way, across message and pass boundaries, a
// resize path and the raw path), the session is left untouched, and the potential-shaped
// absolute term follows its definition.
#include "services/reward/engine/relabeler.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <deque>
#include <filesystem>
#include <opencv2/imgproc.hpp>
#include <string>
#include <thread>

#include "services/reward/engine/session.h"
#include "tests/support/synthetic_frames.h"

namespace ar3l::reward {
namespace {

namespace fs = std::filesystem;
using ar3l::testing::kRingPositions;

struct Step {
  std::string env, episode;
  uint64_t step;
  int position;
  bool raw84;  // at the model size (no resize), else a 128 x 128 render (resized)
};

class RelabelerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("ar3l-relabel-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    auto db = storage::Database::Open((dir_ / "ar3l.db").string());
    ASSERT_TRUE(db.ok()) << db.status().ToString();
    db_ = std::move(*db);
    for (int p = 0; p < kRingPositions; ++p) {
      cv::Mat render = ar3l::testing::RenderRingWorld(p, 128);
      renders_.emplace_back(render.data, render.data + render.total() * 3);
      cv::Mat small;
      cv::resize(render, small, cv::Size(84, 84), 0, 0, cv::INTER_AREA);
      renders84_.emplace_back(small.data, small.data + small.total() * 3);
    }
  }
  void TearDown() override {
    sessions_.clear();
    db_.reset();
    fs::remove_all(dir_);
  }

  SessionSettings Settings() {
    SessionSettings s;
    s.goal = "Keep moving clockwise around the ring.";
    s.rule.k = 3;
    s.rule.tau = 0.5f;  // untrained models hover near 0.5: make the relative rule decide
    s.model.seed = 11;
    s.pairs_per_1000_steps = 0;  // the version must stay where it is
    s.updates_per_1000_steps = 0;
    s.replay_keep_fraction = 1.0;
    return s;
  }

  Session& Open(const std::string& id, const SessionSettings& settings, EngineLimits limits) {
    storage::Session row{id, settings.goal, settings.ToText()};
    EXPECT_TRUE(db_->sessions().Create(row, 1).ok());
    auto session = Session::Open(id, settings, db_.get(), limits, nullptr);
    EXPECT_TRUE(session.ok()) << session.status().ToString();
    sessions_.push_back(std::move(*session));
    return *sessions_.back();
  }

  ObservationView View(const Step& s) {
    ObservationView obs;
    obs.env_id = names_.emplace_back(s.env);
    obs.episode_id = names_.emplace_back(s.episode);
    obs.step = s.step;
    const std::vector<uint8_t>& pixels = (s.raw84 ? renders84_ : renders_)[s.position];
    const uint32_t side = s.raw84 ? 84 : 128;
    obs.frame = {ImageEncoding::kRawRgb8, pixels.data(), pixels.size(), side, side};
    return obs;
  }

  // Three envs: whole episodes, a second episode, gaps, a repeated step, an episode joined
  // mid-way; positions move clockwise with a stall now and then.
  static std::vector<std::vector<Step>> Trajectories() {
    std::vector<std::vector<Step>> envs(3);
    for (uint64_t t = 0; t < 10; ++t) envs[0].push_back({"a", "a1", t, int(t % 12), t % 2 == 0});
    for (uint64_t t = 0; t < 6; ++t) envs[0].push_back({"a", "a2", t, int((5 + t) % 12), true});
    for (uint64_t t : {0, 1, 2, 5, 6, 9, 10}) envs[1].push_back({"b", "b1", t, int(t % 12), true});
    for (uint64_t t = 4; t < 13; ++t) {
      envs[2].push_back({"c", "c1", t, int((t * 2) % 12), false});
      if (t == 7) envs[2].push_back({"c", "c1", t, int((t * 2 + 1) % 12), false});  // a repeat
    }
    return envs;
  }

  // A warm-up env goes round the ring; its sampled pairs get scripted labels (clockwise
  // ahead is better) and the models train on them, so the relative rule has something to say.
  void TrainOnRing(Session& session) {
    for (uint64_t t = 0; t < 240; t += 8) {
      std::vector<ObservationView> batch;
      for (uint64_t u = t; u < t + 8; ++u)
        batch.push_back(View({"warm", "w", u, int(u % 12), true}));
      for (const auto& r : session.ComputeRewards(batch)) ASSERT_TRUE(r.ok());
    }
    // The worker samples behind the steps; on a loaded machine it took over 10 s, and fewer
    // labels left the relative model too weak for the checks below (relative_nonzero 3).
    for (int i = 0; i < 1200 && session.counters().queries_sampled < 100; ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    auto leased = db_->queries().Lease({std::string("s1"), 1000, 60000, "test"}, 2);
    ASSERT_TRUE(leased.ok());
    std::vector<storage::QueryLabel> labels;
    for (const auto& q : *leased) {
      storage::QueryLabel label;
      label.query_id = q.query.id;
      label.record.label = ar3l::testing::RingWorldLabel(
          static_cast<int>(q.first.frame.step % 12), static_cast<int>(q.second.frame.step % 12));
      label.record.source_backend = "scripted";
      labels.push_back(label);
    }
    ASSERT_GE(labels.size(), 50u);
    ASSERT_TRUE(db_->labels().InsertForQueries(labels, 3).ok());
    auto trained = session.TrainNow(300);
    ASSERT_TRUE(trained.ok()) << trained.status().ToString();
  }

  fs::path dir_;
  std::unique_ptr<storage::Database> db_;
  std::vector<std::vector<uint8_t>> renders_, renders84_;
  std::deque<std::string> names_;
  std::vector<std::unique_ptr<Session>> sessions_;
};

// The documented tolerance (proto: RelabelRewards): most fields come out bitwise equal, but
// the encoders' kernels may still round differently at other pass sizes (measured <= 6e-8).
constexpr float kTolerance = 1e-6f;

void ExpectSameBits(float a, float b, const std::string& what, int* differences, float* max_diff) {
  if (std::memcmp(&a, &b, sizeof(float)) != 0) {
    ++*differences;
    *max_diff = std::max(*max_diff, std::fabs(a - b));
    EXPECT_NEAR(a, b, kTolerance) << what;
  }
}

TEST_F(RelabelerTest, RelabelGivesTheLiveRewardsAtTheSameVersion) {
  ComputePool pool(2);
  ComputePool pool_with_background(2, /*background_threads=*/2);  // as the server runs
  EngineLimits limits;
  limits.compute_pool = &pool;
  limits.relabel_pass_frames = 5;  // passes end inside episodes and inside a message
  SessionSettings settings = Settings();
  settings.pairs_per_1000_steps = 1000;  // queries to label, so the relative model learns
  Session& session = Open("s1", settings, limits);
  TrainOnRing(session);
  ASSERT_GT(session.models()->version(), 0u);
  const auto envs = Trajectories();

  // Live: step-major over the envs, in batches of 1..3 observations (different pass sizes).
  std::map<std::tuple<std::string, std::string, uint64_t, int>, RewardValues> live;
  std::vector<size_t> next(envs.size(), 0);
  for (size_t round = 0;; ++round) {
    std::vector<Step> steps;
    for (size_t e = 0; e < envs.size(); ++e) {
      const size_t take = 1 + (round + e) % 2;
      for (size_t i = 0; i < take && next[e] < envs[e].size(); ++i)
        steps.push_back(envs[e][next[e]++]);
    }
    if (steps.empty()) break;
    std::vector<ObservationView> batch;
    for (const Step& s : steps) batch.push_back(View(s));
    const auto results = session.ComputeRewards(batch);
    for (size_t i = 0; i < steps.size(); ++i) {
      ASSERT_TRUE(results[i].ok()) << results[i].status().ToString();
      live[{steps[i].env, steps[i].episode, steps[i].step, steps[i].position}] = *results[i];
    }
  }
  const SessionCounters before = session.counters();

  for (auto [pass_frames, relabel_pool] :
       {std::pair{size_t{5}, &pool}, std::pair{size_t{256}, &pool},
        std::pair{size_t{5}, &pool_with_background}}) {
    EngineLimits relabel_limits = limits;
    relabel_limits.relabel_pass_frames = pass_frames;
    relabel_limits.compute_pool = relabel_pool;
    Relabeler relabeler(session.models(), session.settings(), relabel_limits, nullptr);
    // Env-major (each env's segment whole, as a replay buffer holds it), in messages of 7.
    std::vector<Step> all;
    for (const auto& env : envs) all.insert(all.end(), env.begin(), env.end());
    int differences = 0, compared = 0, relative_nonzero = 0;
    float max_diff = 0;
    for (size_t begin = 0; begin < all.size(); begin += 7) {
      std::vector<Step> message(all.begin() + begin, all.begin() + std::min(all.size(), begin + 7));
      std::vector<ObservationView> batch;
      for (const Step& s : message) batch.push_back(View(s));
      const auto results = relabeler.Rewards(batch);
      for (size_t i = 0; i < message.size(); ++i) {
        ASSERT_TRUE(results[i].ok()) << results[i].status().ToString();
        const RewardValues& want =
            live.at({message[i].env, message[i].episode, message[i].step, message[i].position});
        const RewardValues& got = *results[i];
        const std::string what = "pass " + std::to_string(pass_frames) + " env " + message[i].env +
                                 " episode " + message[i].episode + " step " +
                                 std::to_string(message[i].step);
        // The tau rule gives the same answer unless a probability sits within the tolerance
        // of tau.
        const float tau = session.settings().rule.tau;
        const bool near_tau = std::fabs(want.relative_p_forward - tau) < kTolerance ||
                              std::fabs(want.relative_p_backward - tau) < kTolerance;
        if (!near_tau) {
          EXPECT_EQ(got.relative, want.relative) << what;
        }
        EXPECT_EQ(got.model_version, want.model_version) << what;
        for (auto [name, a, b] :
             {std::tuple{"absolute", want.absolute, got.absolute},
              std::tuple{"dual", want.dual, got.dual},
              std::tuple{"absolute_std", want.absolute_std, got.absolute_std},
              std::tuple{"relative_p_forward", want.relative_p_forward, got.relative_p_forward},
              std::tuple{"relative_p_backward", want.relative_p_backward, got.relative_p_backward},
              std::tuple{"relative_std_forward", want.relative_std_forward,
                         got.relative_std_forward},
              std::tuple{"relative_std_backward", want.relative_std_backward,
                         got.relative_std_backward},
              std::tuple{"absolute_term", want.absolute_term, got.absolute_term}}) {
          ExpectSameBits(a, b, what + " " + name, &differences, &max_diff);
        }
        relative_nonzero += got.relative != 0 ? 1 : 0;
        ++compared;
      }
    }
    EXPECT_EQ(compared, static_cast<int>(live.size()));
    RecordProperty("differing_fields_pass_" + std::to_string(pass_frames), differences);
    EXPECT_GT(relative_nonzero, 5);  // the relative rule had something to decide
    std::printf("relabel pass %zu: %d frames, %d differing fields, largest difference %g, %d "
                "relative rewards not 0\n",
                pass_frames, compared, differences, max_diff, relative_nonzero);
  }

  // The session did not notice.
  const SessionCounters after = session.counters();
  EXPECT_EQ(after.frames, before.frames);
  EXPECT_EQ(after.replay_frames, before.replay_frames);
}

TEST_F(RelabelerTest, TheSessionsStateIsUntouched) {
  EngineLimits limits;
  Session& relabelled = Open("s1", Settings(), limits);
  Session& twin = Open("s2", Settings(), limits);  // the same seed: the same models
  // Both see the same first half live; only one is relabelled (same env ids, other frames).
  std::vector<ObservationView> first_half, other;
  for (uint64_t t = 0; t < 5; ++t) first_half.push_back(View({"a", "ep", t, int(t), true}));
  for (uint64_t t = 0; t < 8; ++t) other.push_back(View({"a", "ep", t, int(11 - t), true}));
  for (Session* s : {&relabelled, &twin}) {
    for (const auto& r : s->ComputeRewards(first_half)) ASSERT_TRUE(r.ok());
  }
  const SessionCounters before = relabelled.counters();
  auto relabeler = relabelled.StartRelabel(std::nullopt);
  ASSERT_TRUE(relabeler.ok()) << relabeler.status().ToString();
  for (const auto& r : (*relabeler)->Rewards(other)) ASSERT_TRUE(r.ok());
  const SessionCounters after = relabelled.counters();
  EXPECT_EQ(after.frames, before.frames);
  EXPECT_EQ(after.frame_errors, before.frame_errors);
  EXPECT_EQ(after.replay_frames, before.replay_frames);
  EXPECT_EQ(after.replay_episodes, before.replay_episodes);
  EXPECT_EQ(after.relabel_calls, before.relabel_calls + 1);
  EXPECT_EQ(after.relabel_frames, before.relabel_frames + other.size());

  // The next live steps continue the live history in both: the same rewards.
  std::vector<ObservationView> second_half;
  for (uint64_t t = 5; t < 9; ++t) second_half.push_back(View({"a", "ep", t, int(t), true}));
  const auto a = relabelled.ComputeRewards(second_half);
  const auto b = twin.ComputeRewards(second_half);
  for (size_t i = 0; i < second_half.size(); ++i) {
    ASSERT_TRUE(a[i].ok() && b[i].ok());
    EXPECT_EQ(a[i]->absolute, b[i]->absolute) << i;
    EXPECT_EQ(a[i]->relative, b[i]->relative) << i;
    EXPECT_EQ(a[i]->relative_p_forward, b[i]->relative_p_forward) << i;
    EXPECT_EQ(a[i]->dual, b[i]->dual) << i;
  }

  auto too_new = relabelled.StartRelabel(1);
  EXPECT_EQ(too_new.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(too_new.status().message().find("min_model_version: 1 is above"), std::string::npos)
      << too_new.status().message();
  EXPECT_TRUE(relabelled.StartRelabel(0).ok());
}

TEST_F(RelabelerTest, ItemErrorsKeepTheOthers) {
  Session& session = Open("s1", Settings(), EngineLimits{});
  auto relabeler = session.StartRelabel(std::nullopt);
  ASSERT_TRUE(relabeler.ok());
  std::vector<uint8_t> garbage(10, 0x5a);
  std::vector<ObservationView> batch = {
      View({"a", "ep", 0, 0, true}), View({"a", "ep", 3, 1, true}), View({"a", "ep", 2, 2, true}),
      View({"b", "ep", 0, 3, true})};
  batch[3].frame.data = garbage.data();
  batch[3].frame.size = garbage.size();
  const auto results = (*relabeler)->Rewards(batch);
  ASSERT_EQ(results.size(), 4u);
  EXPECT_TRUE(results[0].ok());
  EXPECT_TRUE(results[1].ok());
  EXPECT_EQ(results[2].status().code(), StatusCode::kInvalidArgument);  // a step back
  EXPECT_EQ(results[2].status().message().rfind("step: step 2 of env 'a'", 0), 0u)
      << results[2].status().message();
  EXPECT_EQ(results[3].status().message().rfind("frame: raw frame", 0), 0u)
      << results[3].status().message();
  EXPECT_EQ(session.counters().relabel_frames, 2u);
  EXPECT_EQ(session.counters().relabel_frame_errors, 2u);
}

TEST_F(RelabelerTest, PotentialShapedAbsoluteTermFollowsItsDefinition) {
  SessionSettings settings = Settings();
  settings.rule.absolute_term = AbsoluteTerm::kPotential;
  settings.rule.potential_gamma = 0.9f;
  settings.rule.alpha = 0.5f;
  Session& session = Open("s1", settings, EngineLimits{});
  std::vector<ObservationView> batch;
  constexpr int kSteps = 30;
  for (uint64_t t = 0; t < kSteps; ++t)
    batch.push_back(View({"a", "ep", t, int(t * 5 % 12), true}));
  const auto results = session.ComputeRewards(batch);
  double discounted = 0, discount = 1;
  for (int t = 0; t < kSteps; ++t) {
    ASSERT_TRUE(results[t].ok());
    const RewardValues& r = *results[t];
    EXPECT_FLOAT_EQ(r.dual, 0.5f * r.absolute_term + 0.5f * r.relative) << t;
    EXPECT_LE(std::fabs(r.absolute_term), 1.0f);
    if (t == 0) {
      EXPECT_EQ(r.absolute_term, 0.0f);  // first frame of an episode
      continue;
    }
    EXPECT_EQ(r.absolute_term, 0.5f * (0.9f * r.absolute - results[t - 1]->absolute)) << t;
    discounted += discount * r.absolute_term;
    discount *= 0.9;
  }
  // sum_{t=1..T} gamma^(t-1) term_t = gamma^T Phi(x_T) - Phi(x_0), Phi = absolute / 2.
  const double telescoped =
      0.5 * (std::pow(0.9, kSteps - 1) * results[kSteps - 1]->absolute - results[0]->absolute);
  EXPECT_NEAR(discounted, telescoped, 1e-5);
  // The relabel path honours it: the same terms.
  auto relabeler = session.StartRelabel(std::nullopt);
  ASSERT_TRUE(relabeler.ok());
  const auto relabelled = (*relabeler)->Rewards(batch);
  for (int t = 0; t < kSteps; ++t) {
    ASSERT_TRUE(relabelled[t].ok());
    EXPECT_EQ(relabelled[t]->absolute_term, results[t]->absolute_term) << t;
  }
  // The level form: the term is the score itself.
  Session& level = Open("s2", Settings(), EngineLimits{});
  const auto plain = level.ComputeRewards({batch[0], batch[1]});
  EXPECT_EQ(plain[1]->absolute_term, plain[1]->absolute);
}

}  // namespace
}  // namespace ar3l::reward

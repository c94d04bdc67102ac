// The uniform query sampler alone on a real SQLite file: admission by the keep fraction,
// compression of raw frames, queries written with both frames shrunk for the VLM, and no
// pair of identical frames.
#include "services/reward/engine/query_sampler.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <string>
#include <vector>

#include "tests/support/synthetic_frames.h"

namespace ar3l::reward {
namespace {

namespace fs = std::filesystem;

class QuerySamplerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("ar3l-sampler-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    auto db = storage::Database::Open((dir_ / "ar3l.db").string());
    ASSERT_TRUE(db.ok()) << db.status().ToString();
    db_ = std::move(*db);
    settings_.goal = "Keep moving clockwise around the ring.";
    settings_.query_image_max_side = 64;
    ASSERT_TRUE(db_->sessions().Create({"s1", settings_.goal, settings_.ToText()}, 1).ok());
    for (int p = 0; p < 3; ++p) {
      cv::Mat render = ar3l::testing::RenderRingWorld(p, 128);
      renders_.emplace_back(render.data, render.data + render.total() * 3);
    }
  }
  void TearDown() override {
    db_.reset();
    fs::remove_all(dir_);
  }

  ObservationView Obs(uint64_t step, int position) {
    ObservationView obs;
    obs.env_id = "env";
    obs.episode_id = "ep";
    obs.step = step;
    obs.frame = {ImageEncoding::kRawRgb8, renders_[position].data(), renders_[position].size(), 128,
                 128};
    return obs;
  }

  std::unique_ptr<QuerySampler> Sampler() {
    return NewReplayQuerySampler(
        "s1", settings_, db_.get(), DecodeLimits{}, [] { return int64_t{1000}; }, nullptr, nullptr);
  }

  fs::path dir_;
  std::unique_ptr<storage::Database> db_;
  SessionSettings settings_;
  std::vector<std::vector<uint8_t>> renders_;
};

TEST_F(QuerySamplerTest, KeepsTheKeepFractionAndSamplesDistinctShrunkPairs) {
  settings_.replay_keep_fraction = 1.0;
  auto sampler = Sampler();
  SessionCounters empty;
  sampler->AddCounters(&empty);
  EXPECT_EQ(empty.replay_frames, 0u);
  EXPECT_TRUE(sampler->SampleQueries(5).ok());  // nothing held: nothing sampled
  sampler->AddCounters(&empty);
  EXPECT_EQ(empty.queries_sampled, 0u);

  for (int t = 0; t < 6; ++t) sampler->Admit(Obs(t, t % 3), RewardValues{}, nullptr);
  SessionCounters held;
  sampler->AddCounters(&held);
  EXPECT_EQ(held.replay_frames, 6u);
  EXPECT_EQ(held.replay_episodes, 1u);
  EXPECT_GT(held.replay_bytes, 0u);

  ASSERT_TRUE(sampler->SampleQueries(4).ok());
  SessionCounters after;
  sampler->AddCounters(&after);
  EXPECT_EQ(after.queries_sampled, 4u);
  auto leased = db_->queries().Lease({std::string("s1"), 100, 60000, "test"}, 1);
  ASSERT_TRUE(leased.ok());
  ASSERT_EQ(leased->size(), 4u);
  for (const auto& q : *leased) {
    EXPECT_NE(q.first.frame.data, q.second.frame.data);  // never two identical frames
    EXPECT_EQ(q.first.frame.width, 64);                  // shrunk to query_image_max_side
    EXPECT_EQ(q.second.frame.height, 64);
    EXPECT_EQ(q.first.frame.encoding, storage::ImageEncoding::kPng);
  }
}

TEST_F(QuerySamplerTest, AKeepFractionOfZeroKeepsNothing) {
  settings_.replay_keep_fraction = 0.0;
  auto sampler = Sampler();
  for (int t = 0; t < 20; ++t) sampler->Admit(Obs(t, t % 3), RewardValues{}, nullptr);
  SessionCounters c;
  sampler->AddCounters(&c);
  EXPECT_EQ(c.replay_frames, 0u);
}

}  // namespace
}  // namespace ar3l::reward

// The trainer: reproducible from its seed, loss falls, bad pairs rejected, versions advance.
#include "services/reward/trainer.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <random>

#include "tests/support/synthetic_frames.h"

namespace ar3l::reward {
namespace {

// A small set of bar pairs at 84x84 with scripted labels (some -1 to exercise masking).
void AddBarPairs(PreferenceTrainer& trainer, int count, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> quality(0.0, 1.0);
  for (int i = 0; i < count; ++i) {
    const double a = quality(rng), b = quality(rng);
    const auto fa = ar3l::testing::ToModelInput(ar3l::testing::RenderBar(a, 84, i), 84, 84);
    const auto fb = ar3l::testing::ToModelInput(ar3l::testing::RenderBar(b, 84, i + 1000), 84, 84);
    const int label = std::abs(a - b) < 0.05 ? -1 : (b > a ? 1 : 0);
    ASSERT_TRUE(trainer.AddPair(fa.data(), fb.data(), label).ok());
  }
}

std::vector<float> Predictions(RewardModels& models) {
  const auto frame = ar3l::testing::ToModelInput(ar3l::testing::RenderBar(0.5, 84, 7), 84, 84);
  auto encoded = models.Encode(frame.data(), 1);
  EXPECT_TRUE(encoded.ok());
  std::vector<float> out = encoded->embeddings;
  out.push_back(encoded->absolute[0]);
  return out;
}

TEST(TrainerTest, SameSeedSameResultDifferentSeedDifferent) {
  std::vector<std::vector<float>> runs;
  std::vector<std::string> metrics;
  for (uint64_t seed : {3, 3, 4}) {
    ModelConfig config;
    config.seed = seed;
    auto trainer = PreferenceTrainer::Create(config);
    ASSERT_TRUE(trainer.ok());
    AddBarPairs(**trainer, 48, 1);
    auto m = (*trainer)->Train(4);
    ASSERT_TRUE(m.ok()) << m.status().ToString();
    metrics.push_back(m->ToJson());
    runs.push_back(Predictions(*(*trainer)->Snapshot()));
  }
  EXPECT_EQ(metrics[0], metrics[1]);
  EXPECT_EQ(runs[0], runs[1]);
  EXPECT_NE(runs[0], runs[2]);
}

TEST(TrainerTest, LossFallsAndAccuracyRises) {
  ModelConfig config;
  config.seed = 8;
  auto trainer = PreferenceTrainer::Create(config);
  ASSERT_TRUE(trainer.ok());
  AddBarPairs(**trainer, 128, 2);
  auto first = (*trainer)->Train(5);
  ASSERT_TRUE(first.ok());
  const TrainingMetrics start = *first;
  ASSERT_TRUE((*trainer)->Train(60).ok());
  auto last = (*trainer)->Train(10);
  ASSERT_TRUE(last.ok());
  std::printf("absolute loss %.3f -> %.3f, relative loss %.3f -> %.3f\n", start.absolute_loss,
              last->absolute_loss, start.relative_loss, last->relative_loss);
  EXPECT_LT(last->absolute_loss, start.absolute_loss);
  EXPECT_LT(last->relative_loss, start.relative_loss);
  EXPECT_GT(last->relative_accuracy, start.relative_accuracy);
  EXPECT_EQ(last->updates, 75u);
  EXPECT_EQ(last->labels_used, 128u);
}

TEST(TrainerTest, EqualOnlyLabelsTrainTheRelativeModelAndMaskTheAbsolute) {
  auto trainer = PreferenceTrainer::Create(ModelConfig{});
  ASSERT_TRUE(trainer.ok());
  const int n = (*trainer)->frame_floats();
  std::vector<float> a(n, 0.2f), b(n, 0.7f);
  for (int i = 0; i < 4; ++i) ASSERT_TRUE((*trainer)->AddPair(a.data(), b.data(), -1).ok());
  auto m = (*trainer)->Train(2);
  ASSERT_TRUE(m.ok()) << m.status().ToString();
  EXPECT_EQ(m->absolute_loss, 0.0);
  EXPECT_GT(m->relative_loss, 0.0);
}

TEST(TrainerTest, BadPairsAndCallsAreRejected) {
  auto trainer = PreferenceTrainer::Create(ModelConfig{});
  ASSERT_TRUE(trainer.ok());
  const int n = (*trainer)->frame_floats();
  std::vector<float> a(n, 0.5f), nan(n, 0.5f);
  nan[17] = std::nanf("");
  EXPECT_EQ((*trainer)->Train(1).status().code(), StatusCode::kFailedPrecondition);
  EXPECT_EQ((*trainer)->AddPair(a.data(), a.data(), 2).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ((*trainer)->AddPair(a.data(), nan.data(), 1).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ((*trainer)->AddPair(nullptr, a.data(), 1).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ((*trainer)->pair_count(), 0u);
  ASSERT_TRUE((*trainer)->AddPair(a.data(), a.data(), 0).ok());
  EXPECT_EQ((*trainer)->Train(0).status().code(), StatusCode::kInvalidArgument);
  EXPECT_TRUE((*trainer)->Train(1).ok());  // fewer pairs than a batch still trains
}

// should_stop is asked before each update; stopping after n is the same as Train(n), and
// stopping before the first changes nothing.
TEST(TrainerTest, StopsBetweenUpdatesWhenAsked) {
  std::vector<std::vector<float>> predictions;
  std::vector<std::string> metrics;
  for (bool stopped : {true, false}) {
    auto trainer = PreferenceTrainer::Create(ModelConfig{});
    ASSERT_TRUE(trainer.ok());
    AddBarPairs(**trainer, 32, 4);
    int asked = 0;
    auto m = stopped ? (*trainer)->Train(100000, nullptr, [&] { return ++asked > 3; })
                     : (*trainer)->Train(3);
    ASSERT_TRUE(m.ok()) << m.status().ToString();
    EXPECT_EQ(m->updates, 3u);
    if (stopped) {
      EXPECT_EQ(asked, 4);
    }
    auto none = (*trainer)->Train(5, nullptr, [] { return true; });
    ASSERT_TRUE(none.ok());
    EXPECT_EQ(none->ToJson(), m->ToJson());
    metrics.push_back(m->ToJson());
    predictions.push_back(Predictions(*(*trainer)->Snapshot()));
  }
  EXPECT_EQ(metrics[0], metrics[1]);
  EXPECT_EQ(predictions[0], predictions[1]);
}

TEST(TrainerTest, SnapshotsAreIndependentAndVersioned) {
  auto trainer = PreferenceTrainer::Create(ModelConfig{});
  ASSERT_TRUE(trainer.ok());
  AddBarPairs(**trainer, 32, 3);
  auto v1 = (*trainer)->Snapshot();
  const auto before = Predictions(*v1);
  ASSERT_TRUE((*trainer)->Train(3).ok());
  auto v2 = (*trainer)->Snapshot();
  EXPECT_EQ(v1->version(), 1u);
  EXPECT_EQ(v2->version(), 2u);
  EXPECT_EQ(Predictions(*v1), before);  // training never touches a published snapshot
  EXPECT_NE(Predictions(*v2), before);
}

}  // namespace
}  // namespace ar3l::reward

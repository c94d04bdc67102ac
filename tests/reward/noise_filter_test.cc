// The label-noise filter (ModelConfig::noise_filter_quantile): its bookkeeping, that it finds
// flipped labels on a separable set, and that with it off (or not yet warmed up) training is
// what it was.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>

#include "services/reward/label_noise_filter.h"
#include "services/reward/trainer.h"
#include "tests/support/synthetic_frames.h"

namespace ar3l::reward {
namespace {

constexpr int kA = LabelNoiseFilter::kAbsolute;
constexpr int kR = LabelNoiseFilter::kRelative;

TEST(LabelNoiseFilterTest, FlagsTheTopQuantileOfEnsembleLossAfterWarmUp) {
  LabelNoiseFilter filter(0.25, /*warmup_updates=*/10, /*members=*/2);
  filter.Resize(8);
  // Member 0 saw pairs 0..7, member 1 only pairs 0..3; pair 7 gets a NaN (not counted).
  const std::vector<int64_t> all = {0, 1, 2, 3, 4, 5, 6, 7};
  const float nan = std::nanf("");
  const float member0[] = {0.1f, 0.2f, 5.0f, 0.3f, 4.0f, 3.0f, 0.4f, nan};
  filter.Record(kA, 0, all, member0);
  const std::vector<int64_t> some = {0, 1, 2, 3};
  const float member1[] = {0.1f, 9.0f, 0.0f, 0.3f};
  filter.Record(kA, 1, some, member1);
  EXPECT_FLOAT_EQ(filter.EnsembleLoss(kA, 1), 4.6f);
  EXPECT_FLOAT_EQ(filter.EnsembleLoss(kA, 2), 2.5f);
  EXPECT_TRUE(std::isnan(filter.EnsembleLoss(kA, 7)));
  EXPECT_TRUE(std::isnan(filter.EnsembleLoss(kR, 0)));

  filter.Refresh(9);  // still warming up
  EXPECT_EQ(filter.flagged_count(kA), 0u);
  filter.Refresh(10);
  // 7 measured pairs, floor(0.25 * 7) = 1 flagged: pair 1 (4.6) over pair 4 (4.0).
  EXPECT_EQ(filter.flagged_count(kA), 1u);
  EXPECT_TRUE(filter.flagged(kA, 1));
  EXPECT_EQ(filter.flagged_count(kR), 0u);  // nothing measured for the relative model

  // Removing pair 1 moves pair 7 (unmeasured) into its slot.
  filter.RemoveSwappingLast(1);
  EXPECT_EQ(filter.pairs(), 7u);
  EXPECT_FALSE(filter.flagged(kA, 1));
  EXPECT_TRUE(std::isnan(filter.EnsembleLoss(kA, 1)));
  filter.Refresh(11);
  EXPECT_TRUE(filter.flagged(kA, 4));  // 4.0 is now the highest of 6: floor(1.5) = 1
  EXPECT_EQ(filter.flagged_count(kA), 1u);

  // Ties go to the lower index; the flags follow the losses as they change.
  LabelNoiseFilter ties(0.5, 0, 1);
  ties.Resize(4);
  const float equal[] = {1.0f, 1.0f, 1.0f, 1.0f};
  ties.Record(kR, 0, {0, 1, 2, 3}, equal);
  ties.Refresh(0);
  EXPECT_TRUE(ties.flagged(kR, 0));
  EXPECT_TRUE(ties.flagged(kR, 1));
  EXPECT_FALSE(ties.flagged(kR, 2));
  const float lower[] = {0.0f, 0.0f};
  ties.Record(kR, 0, {0, 1}, lower);
  ties.Refresh(1);
  EXPECT_FALSE(ties.flagged(kR, 0));
  EXPECT_TRUE(ties.flagged(kR, 2));
  EXPECT_TRUE(ties.flagged(kR, 3));
}

TEST(LabelNoiseFilterTest, ConfigValidatesAndRoundTripsAndIsAbsentFromTextWhenOff) {
  ModelConfig config;
  const std::string off = config.ToText();
  EXPECT_EQ(off.find("noise_filter"), std::string::npos);  // checkpoints' text unchanged
  config.noise_filter_quantile = 0.6;
  EXPECT_FALSE(config.Validate().ok());
  config.noise_filter_quantile = -0.1;
  EXPECT_FALSE(config.Validate().ok());
  config.noise_filter_quantile = 0.2;
  config.noise_filter_warmup_updates = -1;
  EXPECT_FALSE(config.Validate().ok());
  config.noise_filter_warmup_updates = 150;
  ASSERT_TRUE(config.Validate().ok());
  auto back = ModelConfig::FromText(config.ToText());
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->noise_filter_quantile, 0.2);
  EXPECT_EQ(back->noise_filter_warmup_updates, 150);
  EXPECT_EQ(back->ToText(), config.ToText());
  EXPECT_EQ(back->ArchitectureKey(), ModelConfig{}.ArchitectureKey());
}

// Bars of random length at 48x48, label 1 when the second is longer; `flip` of them flipped
// (exactly, chosen by the seed). Returns which pairs were flipped.
std::vector<bool> AddBarPairs(PreferenceTrainer& trainer, int count, double flip, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> quality(0.0, 1.0);
  std::vector<int> order(count);
  for (int i = 0; i < count; ++i) order[i] = i;
  std::shuffle(order.begin(), order.end(), rng);
  std::vector<bool> flipped(count, false);
  for (int j = 0; j < std::lround(flip * count); ++j) flipped[order[j]] = true;
  for (int i = 0; i < count;) {
    const double a = quality(rng), b = quality(rng);
    if (std::abs(a - b) < 0.1) continue;
    const auto fa = ar3l::testing::ToModelInput(ar3l::testing::RenderBar(a, 64, rng()), 48, 48);
    const auto fb = ar3l::testing::ToModelInput(ar3l::testing::RenderBar(b, 64, rng()), 48, 48);
    const int label = (b > a ? 1 : 0) ^ (flipped[i] ? 1 : 0);
    EXPECT_TRUE(trainer.AddPair(fa.data(), fb.data(), label).ok());
    ++i;
  }
  return flipped;
}

ModelConfig SmallConfig(uint64_t seed) {
  ModelConfig config;
  config.input_width = config.input_height = 48;
  config.learning_rate = 1e-3;
  config.seed = seed;
  return config;
}

TEST(NoiseFilterTrainingTest, FlagsMostlyFlippedPairsAfterWarmUp) {
  ModelConfig config = SmallConfig(5);
  config.noise_filter_quantile = 0.2;
  config.noise_filter_warmup_updates = 80;
  auto trainer = PreferenceTrainer::Create(config);
  ASSERT_TRUE(trainer.ok());
  const int pairs = 160;
  const std::vector<bool> flipped = AddBarPairs(**trainer, pairs, 0.2, 3);
  auto warming = (*trainer)->Train(79);
  ASSERT_TRUE(warming.ok()) << warming.status().ToString();
  EXPECT_EQ(warming->noise_flagged_absolute, 0u);
  EXPECT_EQ(warming->noise_flagged_relative, 0u);
  for (int i = 0; i < pairs; ++i) EXPECT_FALSE((*trainer)->noise_flagged(i, true));
  auto metrics = (*trainer)->Train(41);
  ASSERT_TRUE(metrics.ok()) << metrics.status().ToString();
  EXPECT_EQ(metrics->noise_flagged_absolute, 32u);  // floor(0.2 * 160), every pair measured
  EXPECT_EQ(metrics->noise_flagged_relative, 32u);
  EXPECT_NE(metrics->ToJson().find("\"noise_flagged_absolute\":32"), std::string::npos);
  int hits[2] = {0, 0};
  for (int i = 0; i < pairs; ++i) {
    for (int model = 0; model < 2; ++model) {
      hits[model] += (*trainer)->noise_flagged(i, model == 0) && flipped[i];
    }
  }
  std::printf("flagged pairs that were flipped: absolute %d/32, relative %d/32\n", hits[0],
              hits[1]);
  // Chance is 0.2 * 32 = 6.4.
  EXPECT_GE(hits[0], 24);
  EXPECT_GE(hits[1], 20);
}

std::vector<float> Weights(PreferenceTrainer& trainer) {
  auto models = trainer.Snapshot();
  const auto frames = ar3l::testing::RandomFrames(4, trainer.frame_floats(), 9);
  auto encoded = models->Encode(frames.data(), 4);
  EXPECT_TRUE(encoded.ok());
  std::vector<float> out = encoded->embeddings;
  out.insert(out.end(), encoded->absolute_members.begin(), encoded->absolute_members.end());
  return out;
}

// Off: the loss functions get no weights and run the code they ran before the option
// existed. On but still warming up: every weight is 1, so the weighted mean equals the mean
// (to rounding) and the models stay the same, and a reproducible run stays reproducible.
TEST(NoiseFilterTrainingTest, OffOrWarmingUpTrainsLikeBeforeAndIsReproducible) {
  std::vector<std::vector<float>> outputs;
  std::vector<TrainingMetrics> metrics;
  for (int run = 0; run < 3; ++run) {
    ModelConfig config = SmallConfig(11);
    if (run > 0) {
      config.noise_filter_quantile = 0.3;
      config.noise_filter_warmup_updates = 1000;
    }
    auto trainer = PreferenceTrainer::Create(config);
    ASSERT_TRUE(trainer.ok());
    AddBarPairs(**trainer, 64, 0.2, 4);
    auto m = (*trainer)->Train(6);
    ASSERT_TRUE(m.ok()) << m.status().ToString();
    metrics.push_back(*m);
    outputs.push_back(Weights(**trainer));
  }
  EXPECT_EQ(outputs[1], outputs[2]);
  EXPECT_EQ(metrics[1].ToJson(), metrics[2].ToJson());
  ASSERT_EQ(outputs[0].size(), outputs[1].size());
  for (size_t i = 0; i < outputs[0].size(); ++i) EXPECT_NEAR(outputs[0][i], outputs[1][i], 1e-4);
  EXPECT_NEAR(metrics[0].absolute_loss, metrics[1].absolute_loss, 1e-5);
  EXPECT_NEAR(metrics[0].relative_loss, metrics[1].relative_loss, 1e-5);
  EXPECT_EQ(metrics[0].absolute_accuracy, metrics[1].absolute_accuracy);
  EXPECT_EQ(metrics[0].ToJson().find("noise_flagged"), std::string::npos);
}

// On and past warm-up, two runs with the same seed flag the same pairs and end identical.
TEST(NoiseFilterTrainingTest, FilteringIsDeterministicPerSeed) {
  std::vector<std::vector<float>> outputs;
  std::vector<std::vector<bool>> flags;
  for (int run = 0; run < 2; ++run) {
    ModelConfig config = SmallConfig(12);
    config.noise_filter_quantile = 0.25;
    config.noise_filter_warmup_updates = 3;
    auto trainer = PreferenceTrainer::Create(config);
    ASSERT_TRUE(trainer.ok());
    AddBarPairs(**trainer, 40, 0.2, 6);
    ASSERT_TRUE((*trainer)->Train(8).ok());
    outputs.push_back(Weights(**trainer));
    std::vector<bool> f;
    for (int i = 0; i < 40; ++i) f.push_back((*trainer)->noise_flagged(i, false));
    flags.push_back(f);
  }
  EXPECT_EQ(outputs[0], outputs[1]);
  EXPECT_EQ(flags[0], flags[1]);
  EXPECT_GT(std::count(flags[0].begin(), flags[0].end(), true), 0);
}

// With the relative batch augmentation on (equal pairs appended, orders swapped), the drawn
// pairs keep their places in the batch and are filtered; the appended equal pairs are not.
TEST(NoiseFilterTrainingTest, WorksWithTheRelativeBatchAugmentation) {
  ModelConfig config = SmallConfig(13);
  config.noise_filter_quantile = 0.25;
  config.noise_filter_warmup_updates = 2;
  config.relative_equal_fraction = 0.25;
  config.relative_swap_orders = true;
  auto trainer = PreferenceTrainer::Create(config);
  ASSERT_TRUE(trainer.ok());
  AddBarPairs(**trainer, 40, 0.2, 7);
  auto metrics = (*trainer)->Train(5);
  ASSERT_TRUE(metrics.ok()) << metrics.status().ToString();
  EXPECT_GT(metrics->noise_flagged_relative, 0u);
  EXPECT_LE(metrics->noise_flagged_relative, 10u);  // floor(0.25 * measured pairs <= 40)
  EXPECT_TRUE(std::isfinite(metrics->relative_loss));
}

}  // namespace
}  // namespace ar3l::reward

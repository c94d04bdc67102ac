// The relative model's minibatch augmentation (training_frames.h PairAugmentation, ModelConfig's
// relative_* options): what each option does to a batch, and what training with it gives.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>

#include "services/reward/dual_rule.h"
#include "services/reward/reward_models.h"
#include "services/reward/trainer.h"
#include "services/reward/training_frames.h"
#include "tests/support/synthetic_frames.h"

namespace ar3l::reward {
namespace {

constexpr int kC = 3, kH = 6, kW = 5;
constexpr size_t kFrame = size_t(kC) * kH * kW;

// b pairs whose images are each one distinct constant value: first i = 2i + 1, second
// i = 2i + 2, so every output image can be traced back to its source.
void ConstantBatch(size_t b, std::vector<uint8_t>* pixels, std::vector<int64_t>* labels) {
  pixels->assign(2 * b * kFrame, 0);
  labels->resize(b);
  for (size_t i = 0; i < b; ++i) {
    std::fill_n(pixels->begin() + i * kFrame, kFrame, uint8_t(2 * i + 1));
    std::fill_n(pixels->begin() + (b + i) * kFrame, kFrame, uint8_t(2 * i + 2));
    (*labels)[i] = int64_t(i % 3) - 1;  // -1, 0, 1, -1, ...
  }
}

TEST(ShiftImageTest, MovesContentAndReplicatesTheEdge) {
  std::vector<uint8_t> image(kFrame), out(kFrame);
  for (size_t i = 0; i < kFrame; ++i) image[i] = uint8_t(i);
  ShiftImage(image.data(), kC, kH, kW, 0, 0, out.data());
  EXPECT_EQ(out, image);
  ShiftImage(image.data(), kC, kH, kW, 2, -1, out.data());
  for (int c = 0; c < kC; ++c) {
    for (int y = 0; y < kH; ++y) {
      for (int x = 0; x < kW; ++x) {
        const int sy = std::clamp(y + 1, 0, kH - 1), sx = std::clamp(x - 2, 0, kW - 1);
        ASSERT_EQ(out[(c * kH + y) * kW + x], image[(c * kH + sy) * kW + sx]) << c << y << x;
      }
    }
  }
}

TEST(AugmentPairBatchTest, InactiveLeavesTheBatchAlone) {
  std::vector<uint8_t> pixels, before;
  std::vector<int64_t> labels, labels_before;
  ConstantBatch(4, &pixels, &labels);
  before = pixels;
  labels_before = labels;
  std::mt19937_64 rng(1);
  AugmentPairBatch(PairAugmentation{}, kC, kH, kW, rng, &pixels, &labels);
  EXPECT_EQ(pixels, before);
  EXPECT_EQ(labels, labels_before);
}

TEST(AugmentPairBatchTest, SwapKeepsShapesAndFlipsTheLabelOfSwappedPairs) {
  constexpr size_t b = 30;
  std::vector<uint8_t> pixels;
  std::vector<int64_t> labels, original;
  ConstantBatch(b, &pixels, &labels);
  original = labels;
  PairAugmentation augmentation;
  augmentation.swap_orders = true;
  std::mt19937_64 rng(5);
  AugmentPairBatch(augmentation, kC, kH, kW, rng, &pixels, &labels);
  ASSERT_EQ(labels.size(), b);
  ASSERT_EQ(pixels.size(), 2 * b * kFrame);
  int swapped = 0;
  for (size_t i = 0; i < b; ++i) {
    const uint8_t first = pixels[i * kFrame], second = pixels[(b + i) * kFrame];
    if (first == 2 * i + 1) {
      EXPECT_EQ(second, 2 * i + 2);
      EXPECT_EQ(labels[i], original[i]);
    } else {
      ++swapped;
      EXPECT_EQ(first, 2 * i + 2);
      EXPECT_EQ(second, 2 * i + 1);
      EXPECT_EQ(labels[i], original[i] < 0 ? -1 : 1 - original[i]);
    }
  }
  // A fair coin over 30 pairs: 0 or 30 swaps would mean the option does nothing.
  EXPECT_GT(swapped, 5);
  EXPECT_LT(swapped, 25);
}

TEST(AugmentPairBatchTest, EqualPairsAreAnImageAndItsShiftedCopyLabelledEqual) {
  constexpr size_t b = 8;
  std::vector<uint8_t> pixels;
  std::vector<int64_t> labels, original;
  ConstantBatch(b, &pixels, &labels);
  // Give every image a gradient, so that a shift is visible.
  for (size_t i = 0; i < 2 * b * kFrame; ++i) pixels[i] = uint8_t(pixels[i] * 8 + i % kW);
  const std::vector<uint8_t> before = pixels;
  original = labels;
  PairAugmentation augmentation;
  augmentation.equal_fraction = 0.25;
  std::mt19937_64 rng(9);
  AugmentPairBatch(augmentation, kC, kH, kW, rng, &pixels, &labels);
  ASSERT_EQ(labels.size(), b + 2);
  ASSERT_EQ(pixels.size(), 2 * (b + 2) * kFrame);
  const size_t n = labels.size();
  for (size_t i = 0; i < b; ++i) {  // the drawn pairs are untouched
    EXPECT_EQ(labels[i], original[i]);
    EXPECT_TRUE(std::equal(before.begin() + i * kFrame, before.begin() + (i + 1) * kFrame,
                           pixels.begin() + i * kFrame));
    EXPECT_TRUE(std::equal(before.begin() + (b + i) * kFrame, before.begin() + (b + i + 1) * kFrame,
                           pixels.begin() + (n + i) * kFrame));
  }
  for (size_t i = b; i < n; ++i) {
    EXPECT_EQ(labels[i], -1);
    const uint8_t* first = pixels.data() + i * kFrame;
    const uint8_t* second = pixels.data() + (n + i) * kFrame;
    // The first image is one of the batch's; the second is it shifted by at most 2 pixels.
    bool from_batch = false;
    for (size_t j = 0; j < 2 * b && !from_batch; ++j) {
      from_batch = std::equal(first, first + kFrame, before.begin() + j * kFrame);
    }
    EXPECT_TRUE(from_batch) << "equal pair " << i;
    bool is_shift = false;
    std::vector<uint8_t> shifted(kFrame);
    for (int dx = -2; dx <= 2 && !is_shift; ++dx) {
      for (int dy = -2; dy <= 2 && !is_shift; ++dy) {
        ShiftImage(first, kC, kH, kW, dx, dy, shifted.data());
        is_shift = std::equal(shifted.begin(), shifted.end(), second);
      }
    }
    EXPECT_TRUE(is_shift) << "equal pair " << i;
  }
}

TEST(AugmentPairBatchTest, DeterministicPerSeed) {
  PairAugmentation augmentation;
  augmentation.swap_orders = true;
  augmentation.shift_pixels = 2;
  augmentation.equal_fraction = 0.5;
  std::vector<std::vector<uint8_t>> results;
  for (uint64_t seed : {3, 3, 4}) {
    std::vector<uint8_t> pixels;
    std::vector<int64_t> labels;
    ConstantBatch(6, &pixels, &labels);
    for (size_t i = 0; i < pixels.size(); ++i) pixels[i] = uint8_t(pixels[i] * 8 + i % kW);
    std::mt19937_64 rng(seed);
    AugmentPairBatch(augmentation, kC, kH, kW, rng, &pixels, &labels);
    for (int64_t label : labels) pixels.push_back(uint8_t(label + 1));
    results.push_back(pixels);
  }
  EXPECT_EQ(results[0], results[1]);
  EXPECT_NE(results[0], results[2]);
}

TEST(ModelConfigAugmentationTest, RoundTripsAndKeepsTheDefaultText) {
  ModelConfig config;
  const std::string plain = config.ToText();
  EXPECT_EQ(plain.find("relative_"), std::string::npos) << plain;
  config.relative_swap_orders = true;
  config.relative_shift_pixels = 4;
  config.relative_equal_fraction = 0.25;
  auto parsed = ModelConfig::FromText(config.ToText());
  ASSERT_TRUE(parsed.ok()) << parsed.status().ToString();
  EXPECT_TRUE(parsed->relative_swap_orders);
  EXPECT_EQ(parsed->relative_shift_pixels, 4);
  EXPECT_EQ(parsed->relative_equal_fraction, 0.25);
  config.relative_shift_pixels = 17;
  EXPECT_FALSE(config.Validate().ok());
  config.relative_shift_pixels = 0;
  config.relative_equal_fraction = 1.5;
  EXPECT_FALSE(config.Validate().ok());
}

// Bars of random length; label 1 when the second is longer.
struct Bars {
  std::vector<float> first, second;
  std::vector<int> labels;
};
Bars BarPairs(int count, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> quality(0.0, 1.0);
  Bars bars;
  while (static_cast<int>(bars.labels.size()) < count) {
    const double a = quality(rng), b = quality(rng);
    if (std::abs(a - b) < 0.05) continue;
    const auto fa = ar3l::testing::ToModelInput(ar3l::testing::RenderBar(a, 84, rng()), 84, 84);
    const auto fb = ar3l::testing::ToModelInput(ar3l::testing::RenderBar(b, 84, rng()), 84, 84);
    bars.first.insert(bars.first.end(), fa.begin(), fa.end());
    bars.second.insert(bars.second.end(), fb.begin(), fb.end());
    bars.labels.push_back(b > a ? 1 : 0);
  }
  return bars;
}

struct Judged {
  double accuracy = 0;    // held-out relative accuracy
  double asymmetry = 0;   // mean |P(b better | a, b) - P(a not better | b, a)| on distinct pairs
  double equal_zero = 0;  // share of near-identical pairs whose relative reward is 0
};

Judged TrainAndJudge(bool swap, double equal) {
  ModelConfig config;
  config.seed = 21;
  config.ensemble_size = 1;  // one member is enough to see the option's effect, at 1/3 the cost
  config.relative_swap_orders = swap;
  config.relative_equal_fraction = equal;
  auto trainer = PreferenceTrainer::Create(config);
  EXPECT_TRUE(trainer.ok());
  const Bars train = BarPairs(64, 5), held_out = BarPairs(40, 6);
  const size_t n = (*trainer)->frame_floats();
  for (size_t i = 0; i < train.labels.size(); ++i) {
    EXPECT_TRUE(
        (*trainer)->AddPair(&train.first[i * n], &train.second[i * n], train.labels[i]).ok());
  }
  EXPECT_TRUE((*trainer)->Train(60).ok());
  auto models = (*trainer)->Snapshot();
  Judged out;
  auto accuracy = models->Evaluate(held_out.first.data(), held_out.second.data(),
                                   held_out.labels.data(), int(held_out.labels.size()));
  EXPECT_TRUE(accuracy.ok());
  out.accuracy = accuracy->relative;
  const int count = int(held_out.labels.size());
  auto a = models->Encode(held_out.first.data(), count);
  auto b = models->Encode(held_out.second.data(), count);
  EXPECT_TRUE(a.ok() && b.ok());
  auto distinct = models->Compare(a->embeddings.data(), b->embeddings.data(), count);
  EXPECT_TRUE(distinct.ok());
  for (const Comparison& c : *distinct) {
    out.asymmetry += std::abs(c.forward.better - c.backward.not_better) / count;
  }
  // Near-identical: the same bar (same length and clutter) against itself re-rendered one
  // pixel to the right, as consecutive frames of a still scene.
  std::vector<float> shifted(held_out.first.size());
  std::vector<uint8_t> image(n), moved(n);
  for (int i = 0; i < count; ++i) {
    for (size_t j = 0; j < n; ++j) image[j] = QuantizePixel(held_out.first[i * n + j]);
    ShiftImage(image.data(), 3, 84, 84, 1, 0, moved.data());
    for (size_t j = 0; j < n; ++j) shifted[i * n + j] = moved[j] / 255.0f;
  }
  auto s = models->Encode(shifted.data(), count);
  EXPECT_TRUE(s.ok());
  auto same = models->Compare(a->embeddings.data(), s->embeddings.data(), count);
  EXPECT_TRUE(same.ok());
  for (const Comparison& c : *same) {
    out.equal_zero += (RelativeReward(c.forward, c.backward, 0.52f) == 0.0f) / double(count);
  }
  return out;
}

// Training on both orders makes the head (nearly) antisymmetric, so that the two halves of
// the symmetric tau check agree; training on equal pairs makes near-identical frames
// "neither better" (relative reward 0). Neither costs held-out accuracy on bars.
const Judged& Baseline() {
  static const Judged baseline = TrainAndJudge(false, 0);
  return baseline;
}

TEST(AugmentedTrainingTest, SwapMakesTheHeadAntisymmetric) {
  const Judged& baseline = Baseline();
  const Judged swap = TrainAndJudge(true, 0);
  std::printf("bars, swap: accuracy %.3f -> %.3f, asymmetry %.3f -> %.3f\n", baseline.accuracy,
              swap.accuracy, baseline.asymmetry, swap.asymmetry);
  EXPECT_GE(swap.accuracy, 0.85);
  EXPECT_LT(swap.asymmetry, 0.75 * baseline.asymmetry);
}

TEST(AugmentedTrainingTest, EqualPairsGiveNoRewardBetweenNearIdenticalFrames) {
  const Judged& baseline = Baseline();
  const Judged equal = TrainAndJudge(false, 0.25);
  std::printf("bars, equal pairs: accuracy %.3f -> %.3f, zero on near-identical %.2f -> %.2f\n",
              baseline.accuracy, equal.accuracy, baseline.equal_zero, equal.equal_zero);
  EXPECT_GE(equal.accuracy, 0.85);
  EXPECT_GE(equal.equal_zero, 0.9);
  EXPECT_GT(equal.equal_zero, baseline.equal_zero);
}

}  // namespace
}  // namespace ar3l::reward

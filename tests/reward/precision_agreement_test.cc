// bf16 inference against fp32 on the same trained weights: absolute rewards within 0.02, the
// tau rule's relative reward (-1 / 0 / +1) identical on >= 99.5% of compared pairs. Models are
// trained in fp32 (as sessions train) on bar frames, the RingWorld renders and, when ../shared
// is present, the paper's CartPole and MineDojo pairs; the bf16 snapshot is the same checkpoint
// loaded with inference_precision bf16, as a session's published snapshot is.
//
// Why 0.02: the absolute reward is a tanh score in (-1, 1) and enters the dual reward with
// weight alpha (0.5 by default), so 0.02 moves a dual reward by at most 0.01, 0.5% of its
// range; bfloat16 keeps 8 bits of mantissa (relative rounding 2^-9 = 0.2% per value), and the
// measured worst case over the sets below is printed by each test (docs/benchmarks.md).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <random>

#include "services/reward/dual_rule.h"
#include "services/reward/reward_models.h"
#include "services/reward/trainer.h"
#include "tests/support/synthetic_frames.h"
#include "tests/support/vlm_pairs.h"

namespace ar3l::reward {
namespace {

namespace fs = std::filesystem;
using ar3l::testing::ToModelInput;

constexpr double kAbsoluteTolerance = 0.02;
constexpr double kRelativeAgreement = 0.995;

struct Agreement {
  double max_absolute_diff = 0;
  double mean_absolute_diff = 0;
  int frames = 0;
  int pairs = 0;
  int relative_same = 0;
  int relative_nonzero = 0;    // pairs where fp32's relative reward is +1 or -1
  double max_flip_margin = 0;  // of the pairs that differ: fp32's largest |P - tau| among them
  double relative_share() const { return pairs ? double(relative_same) / pairs : 1.0; }
};

// Frames laid out [count, 3, 84, 84]; pairs (earlier, later) as frame indices.
Agreement Measure(const RewardModels& fp32, const RewardModels& bf16,
                  const std::vector<float>& frames, const std::vector<std::pair<int, int>>& pairs) {
  const int count = static_cast<int>(frames.size() / fp32.frame_floats());
  auto a = fp32.Encode(frames.data(), count);
  auto b = bf16.Encode(frames.data(), count);
  EXPECT_TRUE(a.ok() && b.ok());
  Agreement out;
  if (!a.ok() || !b.ok()) return out;
  out.frames = count;
  for (int i = 0; i < count; ++i) {
    const double diff = std::abs(double(a->absolute[i]) - b->absolute[i]);
    out.max_absolute_diff = std::max(out.max_absolute_diff, diff);
    out.mean_absolute_diff += diff / count;
  }
  const int width = a->embedding_width;
  auto gather = [&](const EncodedFrames& e, bool second) {
    std::vector<float> rows;
    for (const auto& [earlier, later] : pairs) {
      const float* row = e.embedding(second ? later : earlier);
      rows.insert(rows.end(), row, row + width);
    }
    return rows;
  };
  const int n = static_cast<int>(pairs.size());
  auto ca = fp32.Compare(gather(*a, false).data(), gather(*a, true).data(), n);
  auto cb = bf16.Compare(gather(*b, false).data(), gather(*b, true).data(), n);
  EXPECT_TRUE(ca.ok() && cb.ok());
  if (!ca.ok() || !cb.ok()) return out;
  const float tau = RewardRule{}.tau;
  out.pairs = n;
  for (int i = 0; i < n; ++i) {
    const float ra = RelativeReward((*ca)[i].forward, (*ca)[i].backward, tau);
    const float rb = RelativeReward((*cb)[i].forward, (*cb)[i].backward, tau);
    out.relative_same += ra == rb;
    if (ra != rb) {  // how close to tau the pair was: the rule's own borderline
      const auto& f = (*ca)[i];
      const float margin =
          std::min({std::abs(f.forward.better - tau), std::abs(f.backward.not_better - tau),
                    std::abs(f.forward.not_better - tau), std::abs(f.backward.better - tau)});
      out.max_flip_margin = std::max(out.max_flip_margin, double(margin));
    }
    out.relative_nonzero += ra != 0;
  }
  return out;
}

void Report(const char* set, const Agreement& agreement) {
  std::printf(
      "%s: %d frames, absolute |fp32 - bf16| max %.5f mean %.6f; relative reward identical on "
      "%d/%d pairs (%.3f%%), %d of them non-zero in fp32; the pairs that differ were within "
      "%.4f of tau in fp32\n",
      set, agreement.frames, agreement.max_absolute_diff, agreement.mean_absolute_diff,
      agreement.relative_same, agreement.pairs, 100.0 * agreement.relative_share(),
      agreement.relative_nonzero, agreement.max_flip_margin);
  EXPECT_LE(agreement.max_absolute_diff, kAbsoluteTolerance) << set;
  EXPECT_GE(agreement.relative_share(), kRelativeAgreement) << set;
  // The sets must exercise the rule: a model that answers 0 everywhere agrees trivially.
  EXPECT_GE(agreement.relative_nonzero, agreement.pairs / 4) << set;
}

// Every ordered pair of distinct frames among `count`.
std::vector<std::pair<int, int>> AllPairs(int count) {
  std::vector<std::pair<int, int>> pairs;
  for (int a = 0; a < count; ++a) {
    for (int b = 0; b < count; ++b) {
      if (a != b) pairs.push_back({a, b});
    }
  }
  return pairs;
}

// The bf16 twin of a trained snapshot: its checkpoint, loaded with bf16 inference.
std::unique_ptr<RewardModels> Bf16Twin(const RewardModels& fp32) {
  ModelConfig config = fp32.config();
  config.inference_precision = InferencePrecision::kBf16;
  auto bytes = fp32.Serialize();
  EXPECT_TRUE(bytes.ok());
  auto twin = RewardModels::Deserialize(*bytes, &config);
  EXPECT_TRUE(twin.ok()) << twin.status().ToString();
  EXPECT_EQ((*twin)->inference_precision(), InferencePrecision::kBf16);
  return std::move(*twin);
}

std::unique_ptr<RewardModels> Train(uint64_t seed, const std::vector<float>& first,
                                    const std::vector<float>& second,
                                    const std::vector<int>& labels, int updates) {
  ModelConfig config;
  config.seed = seed;
  auto trainer = PreferenceTrainer::Create(config);
  EXPECT_TRUE(trainer.ok());
  const size_t n = (*trainer)->frame_floats();
  for (size_t i = 0; i < labels.size(); ++i) {
    EXPECT_TRUE((*trainer)->AddPair(&first[i * n], &second[i * n], labels[i]).ok());
  }
  EXPECT_TRUE((*trainer)->Train(updates).ok());
  return (*trainer)->Snapshot();
}

#define SKIP_WITHOUT_BF16()                                                     \
  if (!InferencePrecisionSupported(InferencePrecision::kBf16))                  \
  GTEST_SKIP() << "this CPU has no AVX-512 BF16 (or LibTorch no oneDNN): bf16 " \
                  "inference is refused here, so there is nothing to compare"

TEST(PrecisionAgreementTest, Bf16IsRefusedForTheResNetBackbone) {
  ModelConfig config;
  config.backbone = Backbone::kResNet18;
  config.inference_precision = InferencePrecision::kBf16;
  const Status status = config.Validate();
  EXPECT_EQ(status.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(status.message().find("inference_precision"), std::string::npos);
}

TEST(PrecisionAgreementTest, ConfigTextKeepsThePrecisionAndOldTextsReadAsFp32) {
  ModelConfig config;
  EXPECT_EQ(config.ToText().find("inference_precision"), std::string::npos);
  config.inference_precision = InferencePrecision::kBf16;
  auto back = ModelConfig::FromText(config.ToText());
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->inference_precision, InferencePrecision::kBf16);
  EXPECT_EQ(back->ArchitectureKey(), ModelConfig{}.ArchitectureKey());  // not architecture
  auto bad = ModelConfig::FromText("inference_precision=fp16");
  EXPECT_EQ(bad.status().code(), StatusCode::kInvalidArgument);
}

TEST(PrecisionAgreementTest, BarFramesOfATrainedModel) {
  SKIP_WITHOUT_BF16();
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> quality(0.0, 1.0);
  std::vector<float> first, second, frames;
  std::vector<int> labels;
  for (int i = 0; i < 300; ++i) {
    const double a = quality(rng), b = quality(rng);
    if (std::abs(a - b) < 0.03) continue;
    const auto fa = ToModelInput(ar3l::testing::RenderBar(a, 96, rng()), 84, 84);
    const auto fb = ToModelInput(ar3l::testing::RenderBar(b, 96, rng()), 84, 84);
    first.insert(first.end(), fa.begin(), fa.end());
    second.insert(second.end(), fb.begin(), fb.end());
    labels.push_back(b > a ? 1 : 0);
  }
  const auto fp32 = Train(5, first, second, labels, 200);
  const auto bf16 = Bf16Twin(*fp32);
  // Held-out frames: 200 bars, every ordered pair compared.
  for (int t = 0; t < 200; ++t) {
    const auto f = ToModelInput(ar3l::testing::RenderBar(quality(rng), 96, rng()), 84, 84);
    frames.insert(frames.end(), f.begin(), f.end());
  }
  Report("bars", Measure(*fp32, *bf16, frames, AllPairs(200)));
}

TEST(PrecisionAgreementTest, RingWorldRendersOfATrainedModel) {
  SKIP_WITHOUT_BF16();
  std::vector<std::vector<float>> renders;
  std::vector<float> frames;
  for (int p = 0; p < ar3l::testing::kRingPositions; ++p) {
    renders.push_back(ToModelInput(ar3l::testing::RenderRingWorld(p), 84, 84));
    frames.insert(frames.end(), renders.back().begin(), renders.back().end());
  }
  std::mt19937 rng(9);
  std::uniform_int_distribution<int> position(0, ar3l::testing::kRingPositions - 1);
  std::vector<float> first, second;
  std::vector<int> labels;
  while (labels.size() < 400) {
    const int a = position(rng), b = position(rng);
    if (a == b) continue;
    first.insert(first.end(), renders[a].begin(), renders[a].end());
    second.insert(second.end(), renders[b].begin(), renders[b].end());
    labels.push_back(ar3l::testing::RingWorldLabel(a, b));
  }
  const auto fp32 = Train(6, first, second, labels, 800);  // as learning_test.cc's ring
  const auto bf16 = Bf16Twin(*fp32);
  Report("ringworld", Measure(*fp32, *bf16, frames, AllPairs(ar3l::testing::kRingPositions)));
}

// The paper's pairs of one task: <label>/<id>0.png is Image 1, <id>1.png Image 2, label 1 when
// Image 2 is better. Trained on them, measured on every frame of the task and every ordered
// pair of its frames (39,800 for 200 frames): agreement, not accuracy, is asked.
void RealPairsOfTask(const std::string& task, uint64_t seed) {
  const fs::path dir = fs::path(AR3L_SHARED_DIR) / "datasets/vlm-pairs" / task;
  if (!fs::exists(dir)) {
    GTEST_SKIP() << "shared dataset not found at " << dir
                 << " (set up ../shared beside the checkout to run this test)";
  }
  std::vector<float> frames, first, second;
  std::vector<int> labels;
  for (const auto& pair : ar3l::testing::VlmPairsOfTask(dir)) {
    auto a = ar3l::testing::LoadModelInput(pair.first, 84, 84);
    auto b = ar3l::testing::LoadModelInput(pair.second, 84, 84);
    ASSERT_TRUE(a.ok() && b.ok()) << pair.first;
    frames.insert(frames.end(), a->begin(), a->end());
    frames.insert(frames.end(), b->begin(), b->end());
    first.insert(first.end(), a->begin(), a->end());
    second.insert(second.end(), b->begin(), b->end());
    labels.push_back(pair.label);
  }
  ASSERT_GE(labels.size(), 100u);
  const auto fp32 = Train(seed, first, second, labels, 200);
  const auto bf16 = Bf16Twin(*fp32);
  const int count = static_cast<int>(frames.size() / (3 * 84 * 84));
  Report(task.c_str(), Measure(*fp32, *bf16, frames, AllPairs(count)));
}

TEST(PrecisionAgreementTest, RealCartPolePairs) {
  SKIP_WITHOUT_BF16();
  RealPairsOfTask("CartPole-v1", 11);
}

TEST(PrecisionAgreementTest, RealMineDojoPairs) {
  SKIP_WITHOUT_BF16();
  RealPairsOfTask("milk_cow", 12);
  RealPairsOfTask("hunt_cow", 13);
}

}  // namespace
}  // namespace ar3l::reward

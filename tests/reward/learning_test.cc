// The models learn what their labels say: known-quality frames (a bar's length), the cyclic
// RingWorld (relative learns, absolute cannot), and real CartPole frames from the paper's set.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <random>

#include "services/reward/reward_models.h"
#include "services/reward/trainer.h"
#include "tests/support/synthetic_frames.h"
#include "tests/support/vlm_pairs.h"

namespace ar3l::reward {
namespace {

namespace fs = std::filesystem;
using ar3l::testing::ToModelInput;

struct PairSet {
  std::vector<float> first, second;
  std::vector<int> labels;
  void Add(const std::vector<float>& a, const std::vector<float>& b, int label) {
    first.insert(first.end(), a.begin(), a.end());
    second.insert(second.end(), b.begin(), b.end());
    labels.push_back(label);
  }
  int size() const { return static_cast<int>(labels.size()); }
};

void AddAll(PreferenceTrainer& trainer, const PairSet& pairs) {
  const size_t n = trainer.frame_floats();
  for (int i = 0; i < pairs.size(); ++i) {
    ASSERT_TRUE(trainer.AddPair(&pairs.first[i * n], &pairs.second[i * n], pairs.labels[i]).ok());
  }
}

PairAccuracy Evaluate(PreferenceTrainer& trainer, const PairSet& pairs) {
  auto models = trainer.Snapshot();
  auto accuracy =
      models->Evaluate(pairs.first.data(), pairs.second.data(), pairs.labels.data(), pairs.size());
  EXPECT_TRUE(accuracy.ok()) << accuracy.status().ToString();
  return accuracy.ok() ? *accuracy : PairAccuracy{};
}

ModelConfig TestConfig(uint64_t seed) {
  ModelConfig config;
  config.seed = seed;
  return config;
}

// Bars of random length; label 1 when the second bar is longer (the scripted teacher).
PairSet BarPairs(int count, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> quality(0.0, 1.0);
  PairSet pairs;
  while (pairs.size() < count) {
    const double a = quality(rng), b = quality(rng);
    if (std::abs(a - b) < 0.03) continue;  // near-identical pairs are not queried
    pairs.Add(ToModelInput(ar3l::testing::RenderBar(a, 96, rng()), 84, 84),
              ToModelInput(ar3l::testing::RenderBar(b, 96, rng()), 84, 84), b > a ? 1 : 0);
  }
  return pairs;
}

TEST(LearningTest, BothModelsLearnAKnownScalarQuality) {
  auto trainer = PreferenceTrainer::Create(TestConfig(1));
  ASSERT_TRUE(trainer.ok());
  const PairSet train = BarPairs(400, 11), held_out = BarPairs(200, 22);
  AddAll(**trainer, train);
  auto metrics = (*trainer)->Train(300);
  ASSERT_TRUE(metrics.ok()) << metrics.status().ToString();
  const PairAccuracy accuracy = Evaluate(**trainer, held_out);
  RecordProperty("absolute_accuracy", std::to_string(accuracy.absolute));
  RecordProperty("relative_accuracy", std::to_string(accuracy.relative));
  std::printf("bar quality: held-out accuracy absolute %.3f relative %.3f\n", accuracy.absolute,
              accuracy.relative);
  EXPECT_GE(accuracy.absolute, 0.9);
  EXPECT_GE(accuracy.relative, 0.9);
}

// Every ordered pair of distinct ring positions, a few times over (renders are exact, so
// repetition only weights the set); held-out pairs are the same positions, which is the
// question asked: can the model order them at all.
PairSet RingPairs(int count, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> position(0, ar3l::testing::kRingPositions - 1);
  std::vector<std::vector<float>> renders;
  for (int p = 0; p < ar3l::testing::kRingPositions; ++p) {
    renders.push_back(ToModelInput(ar3l::testing::RenderRingWorld(p), 84, 84));
  }
  PairSet pairs;
  while (pairs.size() < count) {
    const int a = position(rng), b = position(rng);
    if (a == b) continue;
    pairs.Add(renders[a], renders[b], ar3l::testing::RingWorldLabel(a, b));
  }
  return pairs;
}

TEST(LearningTest, CyclicOrderIsLearnedByTheRelativeModelOnly) {
  auto trainer = PreferenceTrainer::Create(TestConfig(2));
  ASSERT_TRUE(trainer.ok());
  const PairSet train = RingPairs(600, 33), held_out = RingPairs(300, 44);
  AddAll(**trainer, train);
  ASSERT_TRUE((*trainer)->Train(800).ok());
  const PairAccuracy accuracy = Evaluate(**trainer, held_out);
  std::printf("ringworld: held-out accuracy absolute %.3f relative %.3f\n", accuracy.absolute,
              accuracy.relative);
  RecordProperty("absolute_accuracy", std::to_string(accuracy.absolute));
  RecordProperty("relative_accuracy", std::to_string(accuracy.relative));
  EXPECT_GE(accuracy.relative, 0.9);
  // No global score orders a cycle: at most 0.75 of these pairs can be ordered by one.
  EXPECT_LE(accuracy.absolute, 0.8);
  EXPECT_GE(accuracy.relative - accuracy.absolute, 0.15);
}

std::vector<float> LoadFrame(const std::string& path) {
  auto frame = ar3l::testing::LoadModelInput(path, 84, 84);
  EXPECT_TRUE(frame.ok()) << frame.status().ToString();
  return frame.ok() ? *frame : std::vector<float>(3 * 84 * 84);
}

TEST(LearningTest, RealCartPoleFramesTrainingLossFalls) {
  const fs::path task_dir = fs::path(AR3L_SHARED_DIR) / "datasets/vlm-pairs/CartPole-v1";
  if (!fs::exists(task_dir)) {
    GTEST_SKIP() << "shared dataset not found at " << task_dir
                 << " (set up ../shared beside the checkout to run this test)";
  }
  std::vector<ar3l::testing::VlmPairFiles> files = ar3l::testing::VlmPairsOfTask(task_dir);
  ASSERT_EQ(files.size(), 100u);
  std::shuffle(files.begin(), files.end(), std::mt19937(2024));
  PairSet train, held_out;
  for (size_t i = 0; i < files.size(); ++i) {
    (i < 80 ? train : held_out)
        .Add(LoadFrame(files[i].first), LoadFrame(files[i].second), files[i].label);
  }
  auto trainer = PreferenceTrainer::Create(TestConfig(3));
  ASSERT_TRUE(trainer.ok());
  AddAll(**trainer, train);
  auto start = (*trainer)->Train(5);
  ASSERT_TRUE(start.ok());
  const TrainingMetrics first = *start;
  ASSERT_TRUE((*trainer)->Train(185).ok());
  auto end = (*trainer)->Train(10);
  ASSERT_TRUE(end.ok());
  const PairAccuracy accuracy = Evaluate(**trainer, held_out);
  std::printf(
      "cartpole: train loss absolute %.3f -> %.3f, relative %.3f -> %.3f; "
      "held-out accuracy (20 pairs) absolute %.2f relative %.2f\n",
      first.absolute_loss, end->absolute_loss, first.relative_loss, end->relative_loss,
      accuracy.absolute, accuracy.relative);
  RecordProperty("absolute_accuracy", std::to_string(accuracy.absolute));
  RecordProperty("relative_accuracy", std::to_string(accuracy.relative));
  EXPECT_LT(end->absolute_loss, first.absolute_loss);
  EXPECT_LT(end->relative_loss, first.relative_loss);
}

}  // namespace
}  // namespace ar3l::reward

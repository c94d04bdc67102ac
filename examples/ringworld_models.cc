// RingWorld at model level (the paper's Figure 2, left): a scripted teacher labels pairs of
// ring positions "second is clockwise-ahead by less than half a turn"; both models train on
// the same labels. The relative model learns the cyclic order; no absolute score can.
// Prints training progress, held-out pair accuracy, and the rewards each model gives a
// clockwise step, a counter-clockwise step and standing still, from every position.
#include <cstdio>
#include <random>
#include <thread>

#include "services/reward/dual_rule.h"
#include "services/reward/reward_models.h"
#include "services/reward/trainer.h"
#include "tests/support/synthetic_frames.h"

namespace {

using ar3l::reward::Comparison;
using ar3l::reward::RewardModels;
using ar3l::testing::kRingPositions;

constexpr int kSide = 84;

struct Pairs {
  std::vector<float> first, second;
  std::vector<int> labels;
};

Pairs SamplePairs(const std::vector<std::vector<float>>& renders, int count, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> position(0, kRingPositions - 1);
  Pairs pairs;
  while (static_cast<int>(pairs.labels.size()) < count) {
    const int a = position(rng), b = position(rng);
    if (a == b) continue;  // identical frames are never queried
    pairs.first.insert(pairs.first.end(), renders[a].begin(), renders[a].end());
    pairs.second.insert(pairs.second.end(), renders[b].begin(), renders[b].end());
    pairs.labels.push_back(ar3l::testing::RingWorldLabel(a, b));
  }
  return pairs;
}

// Relative reward of moving from `from` to `to`, with the paper's tau.
float StepReward(const RewardModels& models, const ar3l::reward::EncodedFrames& encoded, int from,
                 int to) {
  auto compared = models.Compare(encoded.embedding(from), encoded.embedding(to), 1);
  const Comparison& c = (*compared)[0];
  return ar3l::reward::RelativeReward(c.forward, c.backward, ar3l::reward::RewardRule{}.tau);
}

}  // namespace

int main() {
  ar3l::reward::ConfigureComputeThreads(static_cast<int>(std::thread::hardware_concurrency()));
  std::vector<std::vector<float>> renders;
  std::vector<float> all_frames;
  for (int p = 0; p < kRingPositions; ++p) {
    renders.push_back(ar3l::testing::ToModelInput(ar3l::testing::RenderRingWorld(p), kSide, kSide));
    all_frames.insert(all_frames.end(), renders.back().begin(), renders.back().end());
  }
  ar3l::reward::ModelConfig config;
  config.seed = 7;
  auto trainer = ar3l::reward::PreferenceTrainer::Create(config);
  if (!trainer.ok()) {
    std::fprintf(stderr, "%s\n", trainer.status().ToString().c_str());
    return 1;
  }
  const Pairs train = SamplePairs(renders, 600, 1), held_out = SamplePairs(renders, 300, 2);
  const int n = (*trainer)->frame_floats();
  for (size_t i = 0; i < train.labels.size(); ++i) {
    (void)(*trainer)->AddPair(&train.first[i * n], &train.second[i * n], train.labels[i]);
  }
  std::printf(
      "RingWorld: %d positions, %zu labelled pairs from the scripted teacher, 3+3 CNN ensembles\n",
      kRingPositions, train.labels.size());
  for (int round = 1; round <= 12; ++round) {
    auto m = (*trainer)->Train(50);
    if (!m.ok()) return 1;
    std::printf("  updates %4llu  absolute loss %.3f acc %.2f | relative loss %.3f acc %.2f\n",
                static_cast<unsigned long long>(m->updates), m->absolute_loss, m->absolute_accuracy,
                m->relative_loss, m->relative_accuracy);
  }
  auto models = (*trainer)->Snapshot();
  auto accuracy =
      models->Evaluate(held_out.first.data(), held_out.second.data(), held_out.labels.data(),
                       static_cast<int>(held_out.labels.size()));
  auto encoded = models->Encode(all_frames.data(), kRingPositions);
  if (!accuracy.ok() || !encoded.ok()) return 1;

  std::printf("\nposition  absolute  relative: clockwise  counter-clockwise  stay\n");
  int clockwise_right = 0, counter_right = 0;
  for (int p = 0; p < kRingPositions; ++p) {
    const float cw = StepReward(*models, *encoded, p, (p + 1) % kRingPositions);
    const float ccw = StepReward(*models, *encoded, p, (p + kRingPositions - 1) % kRingPositions);
    const float stay = StepReward(*models, *encoded, p, p);
    clockwise_right += cw > 0;
    counter_right += ccw < 0;
    std::printf("%8d  %+8.3f  %+19.0f  %+17.0f  %+4.0f\n", p, encoded->absolute[p], cw, ccw, stay);
  }
  std::printf(
      "\nheld-out pair accuracy: relative %.3f, absolute %.3f (no global score can exceed 0.75)\n",
      accuracy->relative, accuracy->absolute);
  std::printf(
      "relative reward: +1 for %d/12 clockwise steps, -1 for %d/12 counter-clockwise steps\n",
      clockwise_right, counter_right);
  std::printf(
      "the absolute model's best state is position %d: an agent maximising it parks there\n",
      static_cast<int>(std::max_element(encoded->absolute.begin(), encoded->absolute.end()) -
                       encoded->absolute.begin()));
  return 0;
}

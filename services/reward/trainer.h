// Training side of a session's reward models: owns a private copy of both ensembles, the
// labelled pairs and the optimisers, and publishes immutable RewardModels snapshots.
// Not thread-safe: one trainer thread per session drives it.
#pragma once

#include <algorithm>
#include <cstdint>
#include <functional>
#include <memory>
#include <vector>

#include "services/common/status.h"
#include "services/reward/model_config.h"
#include "services/reward/reward_models.h"

namespace ar3l::reward {

class ComputePool;

class PreferenceTrainer {
 public:
  ~PreferenceTrainer();
  PreferenceTrainer(const PreferenceTrainer&) = delete;
  PreferenceTrainer& operator=(const PreferenceTrainer&) = delete;

  // Starts from fresh models (seeded by config.seed).
  static StatusOr<std::unique_ptr<PreferenceTrainer>> Create(const ModelConfig& config);
  // Continues from a snapshot (e.g. a restored checkpoint): its weights, version and metrics.
  static StatusOr<std::unique_ptr<PreferenceTrainer>> FromModels(const RewardModels& models);

  const ModelConfig& config() const;
  int frame_floats() const;  // 3 * input_height * input_width

  // Adds one labelled pair. first/second: [3, H, W] floats in [0, 1] at the model input size
  // (kept as 8-bit internally); label: 1 = second better, 0 = first better, -1 = equal/unsure.
  Status AddPair(const float* first, const float* second, int label);
  size_t pair_count() const { return labels_.size(); }

  // Runs `updates` gradient steps. In each, every member of both ensembles takes its own
  // minibatch of batch_size pairs from its own shuffle of the pairs (on the pool's threads at
  // once when one is given; the result is the same). FAILED_PRECONDITION when there are no
  // pairs yet.
  // `should_stop`, when given, is asked before each update; true ends training there (at a
  // shutdown, a client giving up). The metrics then cover the updates run: metrics().updates
  // counts them, and with none run nothing changed.
  StatusOr<TrainingMetrics> Train(int updates, ComputePool* pool = nullptr,
                                  const std::function<bool()>& should_stop = nullptr);
  const TrainingMetrics& metrics() const { return metrics_; }

  // An immutable copy of the current weights with the next version number.
  std::unique_ptr<RewardModels> Snapshot();
  uint64_t version() const { return version_; }
  // Versions only move forward, also across an imported checkpoint with an older number.
  void SetVersionAtLeast(uint64_t version) { version_ = std::max(version_, version); }

 private:
  struct State;
  PreferenceTrainer(std::unique_ptr<State> state, uint64_t version, TrainingMetrics metrics);

  std::unique_ptr<State> state_;
  std::vector<uint8_t> first_pixels_;   // [pairs, 3, H, W]
  std::vector<uint8_t> second_pixels_;  // [pairs, 3, H, W]
  std::vector<int> labels_;
  uint64_t version_ = 0;
  TrainingMetrics metrics_;
};

}  // namespace ar3l::reward

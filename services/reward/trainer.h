// Training side of a session's reward models: owns a private copy of both ensembles, the
// labelled pairs and the optimisers, and publishes immutable RewardModels snapshots.
// Not thread-safe: one trainer thread per session drives it.
#pragma once

#include <algorithm>
#include <cstdint>
#include <functional>
#include <memory>
#include <vector>

#include "common/status.h"
#include "services/reward/model_config.h"
#include "services/reward/reward_models.h"
#include "services/reward/training_frames.h"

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
  // (kept in memory as 8-bit); label: 1 = second better, 0 = first better, -1 = equal/unsure.
  Status AddPair(const float* first, const float* second, int label);
  size_t pair_count() const { return labels_.size(); }

  // Pairs of stored frames, fetched when a minibatch needs them (training_frames.h): `loader`
  // gives a frame's [3, H, W] uint8 pixels at the model input size, and at most
  // `cache_bytes` of them are kept. Call once, before the first AddStoredPair.
  void UseStoredFrames(size_t cache_bytes, TrainingFrames::Loader loader);
  // A pair of stored frames by id; INVALID_ARGUMENT for a bad label or id, FAILED_PRECONDITION
  // without UseStoredFrames. A frame that later fails to load drops every pair that uses it
  // (dropped_pairs counts them); the update that met it is drawn again without them.
  Status AddStoredPair(int64_t first_frame_id, int64_t second_frame_id, int label);
  uint64_t dropped_pairs() const { return dropped_pairs_; }
  // Gives every pair of these two stored frames (in this order) the label `label` (a human
  // overrule); returns how many pairs changed. INVALID_ARGUMENT for a bad label.
  StatusOr<size_t> RelabelStoredPair(int64_t first_frame_id, int64_t second_frame_id, int label);
  const TrainingFrames& frames() const { return *frames_; }

  // Runs `updates` gradient steps. In each, every member of both ensembles takes its own
  // minibatch of batch_size pairs from its own shuffle of the pairs (on the pool's threads at
  // once when one is given; the result is the same). With ModelConfig's relative_* options set,
  // each relative member's minibatch first goes through AugmentPairBatch (training_frames.h)
  // with that member's generator; the relative metrics then count the augmented pairs too.
  // FAILED_PRECONDITION when there are no pairs yet.
  // `should_stop`, when given, is asked before each update; true ends training there (at a
  // shutdown, a client giving up). The metrics then cover the updates run: metrics().updates
  // counts them, and with none run nothing changed.
  StatusOr<TrainingMetrics> Train(int updates, ComputePool* pool = nullptr,
                                  const std::function<bool()>& should_stop = nullptr);
  const TrainingMetrics& metrics() const { return metrics_; }
  // Whether the label-noise filter (ModelConfig::noise_filter_quantile) currently gives pair
  // `pair` (in the order added, while no pair was dropped) weight 0 in the absolute
  // (`absolute` true) or the relative model's loss. False with the filter off.
  bool noise_flagged(size_t pair, bool absolute) const;

  // An immutable copy of the current weights with the next version number.
  std::unique_ptr<RewardModels> Snapshot();
  uint64_t version() const { return version_; }
  // Versions only move forward, also across an imported checkpoint with an older number.
  void SetVersionAtLeast(uint64_t version) { version_ = std::max(version_, version); }

 private:
  struct State;
  PreferenceTrainer(std::unique_ptr<State> state, uint64_t version, TrainingMetrics metrics);

  // Drops every pair that uses `frame` (swap with the last, so the order changes and each
  // member's shuffle starts over).
  void DropPairsWith(TrainingFrames::Handle frame);

  std::unique_ptr<State> state_;
  std::unique_ptr<TrainingFrames> frames_;
  std::vector<TrainingFrames::Handle> first_frames_;   // [pairs]
  std::vector<TrainingFrames::Handle> second_frames_;  // [pairs]
  std::vector<int> labels_;
  uint64_t dropped_pairs_ = 0;
  uint64_t version_ = 0;
  TrainingMetrics metrics_;
};

}  // namespace ar3l::reward

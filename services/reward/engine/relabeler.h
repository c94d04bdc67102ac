// Relabelling: frames a trainer already holds (an off-policy learner's replay buffer) rewarded
// again by one pinned model snapshot, exactly as if they had just been streamed through a
// session from an empty env history — with the session's own rules (pass_scoring.h) but a
// private env history, so the session's streams, replay buffer, sampler, training schedule
// and frame counters are never touched.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <vector>

#include "common/status.h"
#include "services/reward/engine/engine_limits.h"
#include "services/reward/engine/env_streams.h"
#include "services/reward/engine/pass_scoring.h"
#include "services/reward/engine/session_settings.h"
#include "services/reward/reward_models.h"

namespace ar3l::reward {

// What a session counts of its relabel calls (kept apart from the live frame counters).
struct RelabelCounters {
  std::atomic<uint64_t> calls{0};
  std::atomic<uint64_t> frames{0};  // observations rewarded
  std::atomic<uint64_t> frame_errors{0};
};

// One relabel call. Not thread-safe: one caller feeds it, in the call's order.
class Relabeler {
 public:
  // `counters` may be null; it must outlive the relabeler otherwise (the session owns it and
  // shares it).
  Relabeler(std::shared_ptr<const RewardModels> snapshot, const SessionSettings& settings,
            const EngineLimits& limits, std::shared_ptr<RelabelCounters> counters);

  uint64_t model_version() const { return snapshot_->version(); }

  // Rewards `batch` in order; envs continue from the earlier batches of this relabeler. Per
  // item a result, or an error naming the field ("frame: ...", "step: ...", "env_id: ...").
  // Encoder passes of at most EngineLimits::relabel_pass_frames frames run on the compute
  // pool at background priority, this thread taking part.
  std::vector<StatusOr<RewardValues>> Rewards(const std::vector<ObservationView>& batch);
  // Counts observations a front end refused before they reached Rewards.
  void CountRejected(uint64_t count) {
    if (counters_ != nullptr) counters_->frame_errors += count;
  }

 private:
  const std::shared_ptr<const RewardModels> snapshot_;
  const ModelConfig model_;
  const RewardRule rule_;
  const EngineLimits limits_;
  const std::shared_ptr<RelabelCounters> counters_;
  EnvStreams streams_;
};

}  // namespace ar3l::reward

// Live inference of one session: the encoder passes its InferenceBatcher runs over decoded
// requests, scored against the session's env histories (the k-reference rings,
// env_streams.h) with the rules of pass_scoring.h.
//
// A pass pins the newest model snapshot when it starts, so every observation of a request is
// scored by one snapshot. Passes may be started on one thread while another is completed on
// another; the env histories advance under this object's lock, in the order passes complete.
#pragma once

#include <cstddef>
#include <memory>
#include <vector>

#include "common/mutex.h"
#include "services/reward/engine/engine_limits.h"
#include "services/reward/engine/env_streams.h"
#include "services/reward/engine/frame_intake.h"
#include "services/reward/engine/inference_batcher.h"
#include "services/reward/engine/model_snapshot.h"
#include "services/reward/engine/pass_scoring.h"
#include "services/reward/engine/session_settings.h"

namespace ar3l::reward {

class LiveScorer {
 public:
  // `models` must outlive this object and every pass it starts.
  LiveScorer(const SessionSettings& settings, const EngineLimits& limits,
             const ModelSnapshot* models);

  // Converts the requests' frames, in order, into one encoder input ([frames, 3, H, W] floats
  // in [0, 1], on the compute pool) and hands both ensembles' members to the pool. Completing
  // the pass writes the results of every request position in `positions` (a reward, or the
  // pass's error, or "step: ..." for a step that went back). The requests must outlive the
  // pass. Any thread.
  std::unique_ptr<InferenceBatcher::Pass> StartPass(std::vector<DecodedRequest*> requests);

 private:
  class LivePass;
  // Each row's comparison frame and previous score (AdvanceStreams), in row order.
  PassPlan AdvanceEnvStreams(const EncodedFrames& encoded,
                             const std::vector<const ObservationView*>& rows);

  const ModelConfig model_;
  const RewardRule rule_;
  ComputePool* const pool_;
  const ModelSnapshot* const models_;

  Mutex mu_;
  EnvStreams streams_ AR3L_GUARDED_BY(mu_);
};

}  // namespace ar3l::reward

// The reward rules applied to one encoder pass: env-history updates (which earlier frame each
// frame is compared with, and its previous frame's score), the comparison heads, and the
// tau rule, absolute term and dual mix. Shared by live inference (Session) and relabelling
// (Relabeler), so that both follow the same rules by construction.
#pragma once

#include <cstdint>
#include <optional>
#include <string_view>
#include <vector>

#include "common/image.h"
#include "common/status.h"
#include "services/reward/dual_rule.h"
#include "services/reward/engine/env_streams.h"
#include "services/reward/reward_models.h"

namespace ar3l::reward {

// One observation of one env; `frame` points into the caller's request.
struct ObservationView {
  std::string_view env_id;
  std::string_view episode_id;
  uint64_t step = 0;
  ImageView frame;
  std::optional<double> ground_truth;
  std::optional<double> env_reward;
};

// The rewards of one frame (the fields of the proto's Reward).
struct RewardValues {
  float absolute = 0;
  float relative = 0;
  float dual = 0;
  uint64_t model_version = 0;
  float absolute_std = 0;           // members' population std of their tanh scores
  float relative_p_forward = 0.5;   // P(x_t better), member-averaged logits, f(x_ref, x_t)
  float relative_p_backward = 0.5;  // the same from f(x_t, x_ref)
  float relative_std_forward = 0;   // members' std of their own P(x_t better), each order
  float relative_std_backward = 0;
  float absolute_term = 0;  // what entered `dual`: absolute (level) or the shaped term
};

// Rows of `encoded` in the order they were encoded, each with its observation.
// Phase 1, AdvanceStreams (under the caller's lock of `streams`, in arrival order): every row's
// comparison frame and previous score, recorded in `plan`. Phase 2, ScoreRows (no lock): the
// comparison heads in one batch and the rules; per row a result, or the step error of phase 1
// ("step: ...").
struct PassPlan {
  struct Row {
    Status status;      // a step back: the row gets this error
    int compared = -1;  // index into earlier/later, -1 without a comparison
    std::optional<float> previous_absolute;
  };
  std::vector<Row> rows;
  std::vector<float> earlier, later;  // [compared, embedding_width]
  int compared = 0;
};
PassPlan AdvanceStreams(EnvStreams& streams, const EncodedFrames& encoded,
                        const std::vector<const ObservationView*>& rows);
std::vector<StatusOr<RewardValues>> ScoreRows(const RewardModels& snapshot, const RewardRule& rule,
                                              const EncodedFrames& encoded, const PassPlan& plan);

}  // namespace ar3l::reward

// How informative a candidate query pair would be, from the current models' view of its two
// frames: the scores behind the active query strategies (SessionConfig.query_strategy).
// Torch-free: it reads one encoder pass (EncodedFrames) and runs the comparison heads.
#pragma once

#include <vector>

#include "common/status.h"
#include "services/reward/reward_models.h"

namespace ar3l::reward {

struct CandidatePair {
  int first = 0, second = 0;  // rows of the encoder pass
};

struct CandidateScores {
  // Mean over the two models of the members' variance of P(second better): for the absolute
  // members their Bradley-Terry sigmoid(s_second - s_first) on tanh scores (what its loss
  // trains), for the relative members their own softmax of f(first, second). In [0, 0.25].
  double disagreement = 0;
  // Mean over the two models of the binary entropy (bits) of the ensemble-mean P(second
  // better): the absolute members' mean sigmoid, the relative heads' member-averaged logits
  // (as the reward rule reads them). In [0, 1].
  double entropy = 0;
};

// One score per pair. `encoded` must come from `models` (absolute_members and embeddings
// filled); INVALID_ARGUMENT for a row out of range.
StatusOr<std::vector<CandidateScores>> ScoreCandidatePairs(const RewardModels& models,
                                                           const EncodedFrames& encoded,
                                                           const std::vector<CandidatePair>& pairs);

}  // namespace ar3l::reward

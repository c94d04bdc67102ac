#include "services/reward/dual_rule.h"

namespace ar3l::reward {

float RelativeReward(const PairProbabilities& forward, const PairProbabilities& backward,
                     float tau) {
  if (forward.better > tau && backward.not_better > tau) return 1.0f;
  if (forward.not_better > tau && backward.better > tau) return -1.0f;
  return 0.0f;
}

float DualReward(float absolute, float relative, float alpha) {
  return alpha * absolute + (1.0f - alpha) * relative;
}

float PotentialTerm(float absolute, const float* previous, float gamma) {
  if (previous == nullptr) return 0.0f;
  return 0.5f * (gamma * absolute - *previous);
}

float AbsoluteTermOf(const RewardRule& rule, float absolute, const float* previous) {
  return rule.absolute_term == AbsoluteTerm::kPotential
             ? PotentialTerm(absolute, previous, rule.potential_gamma)
             : absolute;
}

uint64_t ComparisonStep(uint64_t t, uint32_t k) { return t < k ? 0 : t - k; }

}  // namespace ar3l::reward

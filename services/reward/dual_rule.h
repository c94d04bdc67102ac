// The reward rules of the paper (Eq. relative and dual), pure arithmetic with no model inside.
#pragma once

#include <cstdint>

namespace ar3l::reward {

// Softmax over the relative head's two classes: [0] = "second not better", [1] = "second better".
struct PairProbabilities {
  float not_better = 0.5f;
  float better = 0.5f;
};

// How the absolute score enters the dual reward.
enum class AbsoluteTerm {
  kLevel,      // absolute(x_t), the paper's form
  kPotential,  // (gamma * absolute(x_t) - absolute(x_prev)) / 2: potential-based shaping
};

struct RewardRule {
  float alpha = 0.5f;  // weight of the absolute term
  float tau = 0.52f;   // confidence threshold of the symmetric check
  uint32_t k = 16;     // offset of the frame compared against
  AbsoluteTerm absolute_term = AbsoluteTerm::kLevel;
  float potential_gamma = 0.99f;  // kPotential only: should equal the learner's discount
};

// forward = softmax(f(x_{t-k}, x_t)), backward = softmax(f(x_t, x_{t-k})).
// +1 when x_t is confidently better in both orders, -1 when confidently worse in both, else 0.
// The inequalities are strict, as in the paper.
float RelativeReward(const PairProbabilities& forward, const PairProbabilities& backward,
                     float tau);

// Both terms live in [-1, 1], so the mix does too.
float DualReward(float absolute, float relative, float alpha);

// The potential-shaped absolute term with potential Phi = absolute / 2:
// gamma * Phi(x_t) - Phi(x_prev). Halved so that it stays in [-1, 1] for scores in [-1, 1]
// and gamma in [0, 1]; a constant factor on Phi is still a potential, so the shaping
// argument (optimal policies unchanged) holds. `previous` null (first frame of an episode):
// 0. Over an episode x_0..x_T the discounted sum of the terms of steps 1..T,
// sum_t gamma^(t-1) * term_t, telescopes to gamma^T Phi(x_T) - Phi(x_0).
float PotentialTerm(float absolute, const float* previous, float gamma);

// The term that enters DualReward under `rule`: the score itself (kLevel) or PotentialTerm.
float AbsoluteTermOf(const RewardRule& rule, float absolute, const float* previous);

// Which earlier step of the same episode step t is compared with: t - k, or the episode's
// first frame (step 0) while t < k. Only meaningful for t > 0; at t = 0 there is no comparison.
uint64_t ComparisonStep(uint64_t t, uint32_t k);

// True when step t has a comparison at all (t = 0 gives a relative reward of 0).
inline bool HasComparison(uint64_t t) { return t > 0; }

}  // namespace ar3l::reward

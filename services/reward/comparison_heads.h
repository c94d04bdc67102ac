// The relative ensemble's comparison heads (concat(e_first, e_second) -> Linear -> ReLU ->
// Linear -> 2 logits, per member) evaluated in plain C++ with a fixed summation order, so that
// a pair gets the same bits whatever else is in its batch. Through LibTorch the heads' GEMMs
// pick their kernels by batch size: the same pair differed by up to 3e-8 in P(better) between
// a live pass and a relabel pass (tests/engine/relabeler_test.cc), and bitwise-equal relabels
// are the contract. ~0.1 MFLOP per frame (both orders, 3 members), against 31.7 for the
// encoders. Torch-free: the weights are copied out of the networks once per snapshot.
#pragma once

#include <vector>

#include "services/reward/dual_rule.h"

namespace ar3l::reward {

struct PairComparison {
  PairProbabilities forward;   // softmax of the member-averaged logits of f(earlier, later)
  PairProbabilities backward;  // ... of f(later, earlier)
  float spread_forward = 0;    // population std over members of their own P(later better)
  float spread_backward = 0;
};

class ComparisonHeads {
 public:
  struct Member {
    // hidden: [head_hidden, 2 * embedding_dim] row-major, as torch::nn::Linear stores it;
    // logits: [2, head_hidden].
    std::vector<float> hidden_weight, hidden_bias, logits_weight, logits_bias;
  };
  ComparisonHeads() = default;
  ComparisonHeads(int embedding_dim, int head_hidden, const std::vector<Member>& members);

  // earlier/later: [count, members * embedding_dim] frame-major embeddings (as EncodedFrames
  // holds them). out: count comparisons.
  void Compare(const float* earlier, const float* later, int count, PairComparison* out) const;

  int members() const { return members_; }

 private:
  // Member m's two logits of f(first, second).
  void Logits(int m, const float* first, const float* second, float* hidden, float out[2]) const;

  int embedding_dim_ = 0, head_hidden_ = 0, members_ = 0;
  // Per member: hidden weight transposed to [2 * embedding_dim, head_hidden], so the inner
  // loop runs over hidden units (vectorisable without reordering any sum).
  std::vector<std::vector<float>> hidden_t_, hidden_bias_, logits_weight_, logits_bias_;
};

}  // namespace ar3l::reward

#include "services/reward/comparison_heads.h"

#include <algorithm>
#include <cmath>

namespace ar3l::reward {
namespace {

// Softmax of two logits as the pair (not better, better), in float.
PairProbabilities Softmax2(float not_better, float better) {
  const float top = std::max(not_better, better);
  const float e0 = std::exp(not_better - top), e1 = std::exp(better - top);
  const float sum = e0 + e1;
  return {e0 / sum, e1 / sum};
}

float PopulationStd(const std::vector<float>& values) {
  if (values.size() < 2) return 0.0f;
  double mean = 0;
  for (float v : values) mean += v;
  mean /= static_cast<double>(values.size());
  double squares = 0;
  for (float v : values) squares += (v - mean) * (v - mean);
  return static_cast<float>(std::sqrt(squares / static_cast<double>(values.size())));
}

// hidden[j] += sum over i of w[i][j] * x[i], i in order: one axpy per input, vectorised over j.
__attribute__((target_clones("avx2", "default"))) void AccumulateHidden(const float* w,
                                                                        const float* x, int inputs,
                                                                        int h, float* hidden) {
  for (int i = 0; i < inputs; ++i) {
    const float xi = x[i];
    const float* row = w + static_cast<size_t>(i) * h;
    for (int j = 0; j < h; ++j) hidden[j] += row[j] * xi;
  }
}

}  // namespace

ComparisonHeads::ComparisonHeads(int embedding_dim, int head_hidden,
                                 const std::vector<Member>& members)
    : embedding_dim_(embedding_dim),
      head_hidden_(head_hidden),
      members_(static_cast<int>(members.size())) {
  const int inputs = 2 * embedding_dim;
  for (const Member& m : members) {
    std::vector<float> transposed(static_cast<size_t>(inputs) * head_hidden);
    for (int j = 0; j < head_hidden; ++j) {
      for (int i = 0; i < inputs; ++i) {
        transposed[static_cast<size_t>(i) * head_hidden + j] =
            m.hidden_weight[static_cast<size_t>(j) * inputs + i];
      }
    }
    hidden_t_.push_back(std::move(transposed));
    hidden_bias_.push_back(m.hidden_bias);
    logits_weight_.push_back(m.logits_weight);
    logits_bias_.push_back(m.logits_bias);
  }
}

void ComparisonHeads::Logits(int m, const float* first, const float* second, float* hidden,
                             float out[2]) const {
  const int h = head_hidden_, e = embedding_dim_;
  const float* w = hidden_t_[m].data();
  std::copy(hidden_bias_[m].begin(), hidden_bias_[m].end(), hidden);
  // hidden[j] = b[j] + sum_i W[j][i] x[i], each sum in input order i = 0 .. 2E-1.
  AccumulateHidden(w, first, e, h, hidden);
  AccumulateHidden(w + static_cast<size_t>(e) * h, second, e, h, hidden);
  const float* w2 = logits_weight_[m].data();
  for (int c = 0; c < 2; ++c) {
    float sum = logits_bias_[m][c];
    for (int j = 0; j < h; ++j)
      sum += w2[static_cast<size_t>(c) * h + j] * std::max(hidden[j], 0.f);
    out[c] = sum;
  }
}

void ComparisonHeads::Compare(const float* earlier, const float* later, int count,
                              PairComparison* out) const {
  const size_t width = static_cast<size_t>(members_) * embedding_dim_;
  std::vector<float> hidden(head_hidden_);
  std::vector<float> member_forward(members_), member_backward(members_);
  for (int n = 0; n < count; ++n) {
    const float* a = earlier + n * width;
    const float* b = later + n * width;
    float forward_sum[2] = {0, 0}, backward_sum[2] = {0, 0};
    for (int m = 0; m < members_; ++m) {
      float forward[2], backward[2];
      Logits(m, a + m * embedding_dim_, b + m * embedding_dim_, hidden.data(), forward);
      Logits(m, b + m * embedding_dim_, a + m * embedding_dim_, hidden.data(), backward);
      member_forward[m] = Softmax2(forward[0], forward[1]).better;
      member_backward[m] = Softmax2(backward[0], backward[1]).not_better;
      for (int c = 0; c < 2; ++c) {
        forward_sum[c] += forward[c];
        backward_sum[c] += backward[c];
      }
    }
    const float scale = 1.0f / static_cast<float>(members_);
    out[n].forward = Softmax2(forward_sum[0] * scale, forward_sum[1] * scale);
    out[n].backward = Softmax2(backward_sum[0] * scale, backward_sum[1] * scale);
    out[n].spread_forward = PopulationStd(member_forward);
    out[n].spread_backward = PopulationStd(member_backward);
  }
}

}  // namespace ar3l::reward

// Label-noise handling for the trainer (ModelConfig::noise_filter_quantile): the "small-loss"
// rule. Every training minibatch already computes each pair's loss under the member that
// drew it; the filter keeps each member's latest loss per pair, and the pair's loss under the
// ensemble is the mean over the members that have seen it. Once the trainer has run
// `warmup_updates` updates, the share `quantile` of pairs with the highest ensemble loss is
// flagged, per model, after every update, and flagged pairs get weight 0 in that model's loss
// (their loss is still measured, so a pair the models come to agree with is let back in).
// Torch-free and deterministic: ties go to the lower pair index.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

namespace ar3l::reward {

class LabelNoiseFilter {
 public:
  static constexpr int kAbsolute = 0;
  static constexpr int kRelative = 1;

  LabelNoiseFilter(double quantile, uint64_t warmup_updates, int members);
  bool enabled() const { return quantile_ > 0; }
  size_t pairs() const { return pairs_; }

  // Pairs are indexed as in the trainer. Resize keeps existing pairs and adds unseen ones.
  void Resize(size_t pairs);
  // Mirrors the trainer's removal of pair i (the last pair moves into slot i).
  void RemoveSwappingLast(size_t i);
  void Clear() { Resize(0); }

  // Member `member` of `model` measured `losses[j]` on pair `pairs[j]`; NaN = not counted
  // (the absolute model's "equal" labels).
  void Record(int model, int member, const std::vector<int64_t>& pairs, const float* losses);
  // Recomputes the flags once `updates_done` >= warmup (before that nothing is flagged).
  void Refresh(uint64_t updates_done);

  bool flagged(int model, size_t pair) const { return flags_[model][pair] != 0; }
  uint64_t flagged_count(int model) const { return flagged_count_[model]; }
  // The pair's mean loss over the members that have measured it; NaN when none has.
  float EnsembleLoss(int model, size_t pair) const;

 private:
  double quantile_;
  uint64_t warmup_updates_;
  int members_;
  size_t pairs_ = 0;
  std::vector<float> losses_[2];   // [pairs, members], NaN = not measured
  std::vector<uint8_t> flags_[2];  // [pairs]
  uint64_t flagged_count_[2] = {0, 0};
};

}  // namespace ar3l::reward

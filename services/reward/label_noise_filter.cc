#include "services/reward/label_noise_filter.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

namespace ar3l::reward {

namespace {
constexpr float kUnseen = std::numeric_limits<float>::quiet_NaN();
}  // namespace

LabelNoiseFilter::LabelNoiseFilter(double quantile, uint64_t warmup_updates, int members)
    : quantile_(quantile), warmup_updates_(warmup_updates), members_(std::max(members, 1)) {}

void LabelNoiseFilter::Resize(size_t pairs) {
  pairs_ = pairs;
  for (int model = 0; model < 2; ++model) {
    losses_[model].resize(pairs * members_, kUnseen);
    flags_[model].resize(pairs, 0);
    flagged_count_[model] = std::count(flags_[model].begin(), flags_[model].end(), 1);
  }
}

void LabelNoiseFilter::RemoveSwappingLast(size_t i) {
  if (i >= pairs_) return;
  const size_t last = pairs_ - 1;
  for (int model = 0; model < 2; ++model) {
    std::copy_n(losses_[model].begin() + last * members_, members_,
                losses_[model].begin() + i * members_);
    flags_[model][i] = flags_[model][last];
  }
  Resize(last);
}

void LabelNoiseFilter::Record(int model, int member, const std::vector<int64_t>& pairs,
                              const float* losses) {
  for (size_t j = 0; j < pairs.size(); ++j) {
    const size_t pair = static_cast<size_t>(pairs[j]);
    if (pair < pairs_) losses_[model][pair * members_ + member] = losses[j];
  }
}

float LabelNoiseFilter::EnsembleLoss(int model, size_t pair) const {
  double sum = 0;
  int seen = 0;
  for (int m = 0; m < members_; ++m) {
    const float loss = losses_[model][pair * members_ + m];
    if (std::isnan(loss)) continue;
    sum += loss;
    ++seen;
  }
  return seen ? static_cast<float>(sum / seen) : kUnseen;
}

void LabelNoiseFilter::Refresh(uint64_t updates_done) {
  if (!enabled() || updates_done < warmup_updates_) return;
  std::vector<std::pair<float, size_t>> ranked;  // (ensemble loss, pair) of measured pairs
  for (int model = 0; model < 2; ++model) {
    ranked.clear();
    for (size_t pair = 0; pair < pairs_; ++pair) {
      const float loss = EnsembleLoss(model, pair);
      if (!std::isnan(loss)) ranked.emplace_back(loss, pair);
    }
    const size_t flag = static_cast<size_t>(std::floor(quantile_ * ranked.size()));
    // Highest loss first; equal losses: lower index first, so the choice is deterministic.
    auto higher = [](const std::pair<float, size_t>& a, const std::pair<float, size_t>& b) {
      return a.first != b.first ? a.first > b.first : a.second < b.second;
    };
    if (flag > 0 && flag < ranked.size()) {
      std::nth_element(ranked.begin(), ranked.begin() + flag, ranked.end(), higher);
    }
    std::fill(flags_[model].begin(), flags_[model].end(), 0);
    for (size_t j = 0; j < flag; ++j) flags_[model][ranked[j].second] = 1;
    flagged_count_[model] = flag;
  }
}

}  // namespace ar3l::reward

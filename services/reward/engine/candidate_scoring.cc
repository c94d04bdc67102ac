#include "services/reward/engine/candidate_scoring.h"

#include <algorithm>
#include <cmath>
#include <string>

namespace ar3l::reward {
namespace {

double BinaryEntropyBits(double p) {
  if (p <= 0.0 || p >= 1.0) return 0.0;
  return -(p * std::log2(p) + (1.0 - p) * std::log2(1.0 - p));
}

}  // namespace

StatusOr<std::vector<CandidateScores>> ScoreCandidatePairs(const RewardModels& models,
                                                           const EncodedFrames& encoded,
                                                           const std::vector<CandidatePair>& pairs) {
  const int members = models.config().ensemble_size;
  if (encoded.absolute_members.size() != size_t(encoded.count) * members ||
      encoded.embedding_width != models.embedding_width()) {
    return InvalidArgumentError("candidate scoring: the encoder pass is not of these models");
  }
  std::vector<float> earlier, later;
  earlier.reserve(pairs.size() * encoded.embedding_width);
  later.reserve(pairs.size() * encoded.embedding_width);
  for (size_t i = 0; i < pairs.size(); ++i) {
    const CandidatePair& pair = pairs[i];
    for (int row : {pair.first, pair.second}) {
      if (row < 0 || row >= encoded.count) {
        return InvalidArgumentError("candidate scoring: pairs[" + std::to_string(i) + "] row " +
                                    std::to_string(row) + " is outside 0.." +
                                    std::to_string(encoded.count - 1));
      }
    }
    earlier.insert(earlier.end(), encoded.embedding(pair.first),
                   encoded.embedding(pair.first) + encoded.embedding_width);
    later.insert(later.end(), encoded.embedding(pair.second),
                 encoded.embedding(pair.second) + encoded.embedding_width);
  }
  std::vector<CandidateScores> out(pairs.size());
  if (pairs.empty()) return out;
  auto compared = models.Compare(earlier.data(), later.data(), static_cast<int>(pairs.size()));
  if (!compared.ok()) return compared.status();
  for (size_t i = 0; i < pairs.size(); ++i) {
    const float* first = encoded.absolute_members.data() + size_t(pairs[i].first) * members;
    const float* second = encoded.absolute_members.data() + size_t(pairs[i].second) * members;
    double sum = 0, sum_squares = 0;
    for (int m = 0; m < members; ++m) {
      const double p = 1.0 / (1.0 + std::exp(double(first[m]) - double(second[m])));
      sum += p;
      sum_squares += p * p;
    }
    const double absolute_mean = sum / members;
    const double absolute_variance = std::max(0.0, sum_squares / members - absolute_mean * absolute_mean);
    const Comparison& relative = (*compared)[i];
    const double relative_variance = double(relative.spread_forward) * relative.spread_forward;
    out[i].disagreement = (absolute_variance + relative_variance) / 2;
    out[i].entropy =
        (BinaryEntropyBits(absolute_mean) + BinaryEntropyBits(relative.forward.better)) / 2;
  }
  return out;
}

}  // namespace ar3l::reward

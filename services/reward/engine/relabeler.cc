#include "services/reward/engine/relabeler.h"

#include <algorithm>

#include "services/reward/engine/batch_input.h"

namespace ar3l::reward {

Relabeler::Relabeler(std::shared_ptr<const RewardModels> snapshot, const SessionSettings& settings,
                     const EngineLimits& limits, std::shared_ptr<RelabelCounters> counters)
    : snapshot_(std::move(snapshot)),
      model_(settings.model),
      rule_(settings.rule),
      limits_(limits),
      counters_(std::move(counters)),
      streams_(settings.rule.k, settings.model.ensemble_size * settings.model.embedding_dim,
               limits.max_envs_per_session) {}

std::vector<StatusOr<RewardValues>> Relabeler::Rewards(const std::vector<ObservationView>& batch) {
  PreparedBatch prepared = PrepareBatch(batch, model_, limits_.decode);
  const size_t pass_frames = std::max<size_t>(1, limits_.relabel_pass_frames);
  constexpr auto kBackground = ComputePool::Priority::kBackground;
  for (size_t begin = 0; begin < prepared.valid.size(); begin += pass_frames) {
    const size_t count = std::min(pass_frames, prepared.valid.size() - begin);
    const std::vector<float> pixels = EncoderInput(prepared.frames.data() + begin, count, model_,
                                                   limits_.compute_pool, kBackground);
    auto fail_pass = [&](const Status& status) {
      for (size_t j = begin; j < begin + count; ++j) prepared.results[prepared.valid[j]] = status;
    };
    auto pass = snapshot_->StartEncode(pixels.data(), static_cast<int>(count), limits_.compute_pool,
                                       kBackground);
    if (!pass.ok()) {
      fail_pass(pass.status());
      continue;
    }
    (*pass)->Help();
    auto encoded = (*pass)->Finish();
    if (!encoded.ok()) {
      fail_pass(encoded.status());
      continue;
    }
    std::vector<const ObservationView*> rows;
    rows.reserve(count);
    for (size_t j = begin; j < begin + count; ++j) rows.push_back(&batch[prepared.valid[j]]);
    const PassPlan plan = AdvanceStreams(streams_, *encoded, rows);
    std::vector<StatusOr<RewardValues>> scored = ScoreRows(*snapshot_, rule_, *encoded, plan);
    for (size_t j = 0; j < count; ++j) {
      prepared.results[prepared.valid[begin + j]] = std::move(scored[j]);
    }
  }
  if (counters_ != nullptr) {
    uint64_t ok = 0;
    for (const auto& result : prepared.results) ok += result.ok() ? 1 : 0;
    counters_->frames += ok;
    counters_->frame_errors += prepared.results.size() - ok;
  }
  return std::move(prepared.results);
}

}  // namespace ar3l::reward

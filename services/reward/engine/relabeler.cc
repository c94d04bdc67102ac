#include "services/reward/engine/relabeler.h"

#include <algorithm>

#include "services/reward/engine/frame_intake.h"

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
  DecodedRequest intake = DecodeRequest(batch, model_, limits_.decode);
  const size_t pass_frames = std::max<size_t>(1, limits_.relabel_pass_frames);
  ComputePool* pool = limits_.compute_pool;
  constexpr auto kBackground = ComputePool::Priority::kBackground;
  // With background threads the encoders run there, and this thread converts the next pass
  // and scores the previous one meanwhile; passes overlap by one, and env histories still
  // advance in order.
  const bool background_threads = pool != nullptr && pool->background_threads() > 0;
  struct Pass {
    size_t begin = 0, count = 0;
    std::vector<float> pixels;  // read by `encoding` until it finishes
    StatusOr<std::unique_ptr<EncoderPass>> encoding = InternalError("not started");
  };
  auto start = [&](size_t begin) {
    auto pass = std::make_unique<Pass>();
    pass->begin = begin;
    pass->count = std::min(pass_frames, intake.positions.size() - begin);
    pass->pixels = EncoderInput(intake.frames.data() + begin, pass->count, model_,
                                background_threads ? nullptr : pool, kBackground);
    pass->encoding = snapshot_->StartEncode(pass->pixels.data(), static_cast<int>(pass->count),
                                            pool, kBackground);
    return pass;
  };
  auto complete = [&](Pass& pass) {
    auto fail = [&](const Status& status) {
      for (size_t j = pass.begin; j < pass.begin + pass.count; ++j) {
        intake.results[intake.positions[j]] = status;
      }
    };
    if (!pass.encoding.ok()) return fail(pass.encoding.status());
    (*pass.encoding)->Help();  // runs the members here only without background threads
    auto encoded = (*pass.encoding)->Finish();
    if (!encoded.ok()) return fail(encoded.status());
    std::vector<const ObservationView*> rows;
    rows.reserve(pass.count);
    for (size_t j = pass.begin; j < pass.begin + pass.count; ++j) {
      rows.push_back(&batch[intake.positions[j]]);
    }
    const PassPlan plan = AdvanceStreams(streams_, *encoded, rows);
    std::vector<StatusOr<RewardValues>> scored = ScoreRows(*snapshot_, rule_, *encoded, plan);
    for (size_t j = 0; j < pass.count; ++j) {
      intake.results[intake.positions[pass.begin + j]] = std::move(scored[j]);
    }
  };
  std::unique_ptr<Pass> current;
  for (size_t begin = 0; begin < intake.positions.size(); begin += pass_frames) {
    std::unique_ptr<Pass> next = start(begin);
    if (current != nullptr) complete(*current);
    current = std::move(next);
  }
  if (current != nullptr) complete(*current);
  if (counters_ != nullptr) {
    uint64_t ok = 0;
    for (const auto& result : intake.results) ok += result.ok() ? 1 : 0;
    counters_->frames += ok;
    counters_->frame_errors += intake.results.size() - ok;
  }
  return std::move(intake.results);
}

}  // namespace ar3l::reward

#include "services/reward/engine/pass_scoring.h"

#include <string>

namespace ar3l::reward {

PassPlan AdvanceStreams(EnvStreams& streams, const EncodedFrames& encoded,
                        const std::vector<const ObservationView*>& rows) {
  PassPlan plan;
  plan.rows.resize(rows.size());
  const int width = encoded.embedding_width;
  for (size_t row = 0; row < rows.size(); ++row) {
    const ObservationView& obs = *rows[row];
    const float* embedding = encoded.embedding(static_cast<int>(row));
    auto context = streams.Advance(std::string(obs.env_id), std::string(obs.episode_id), obs.step,
                                   embedding, encoded.absolute[row]);
    PassPlan::Row& out = plan.rows[row];
    if (!context.ok()) {
      out.status = Status(context.status().code(), "step: " + context.status().message());
      continue;
    }
    out.previous_absolute = context->previous_absolute;
    if (!context->reference.has_value()) continue;
    plan.earlier.insert(plan.earlier.end(), context->reference->begin(), context->reference->end());
    plan.later.insert(plan.later.end(), embedding, embedding + width);
    out.compared = plan.compared++;
  }
  return plan;
}

std::vector<StatusOr<RewardValues>> ScoreRows(const RewardModels& snapshot, const RewardRule& rule,
                                              const EncodedFrames& encoded, const PassPlan& plan) {
  std::vector<StatusOr<RewardValues>> results(plan.rows.size(), InternalError("not scored"));
  auto comparisons = snapshot.Compare(plan.earlier.data(), plan.later.data(), plan.compared);
  if (!comparisons.ok()) {
    for (auto& result : results) result = comparisons.status();
    return results;
  }
  for (size_t row = 0; row < plan.rows.size(); ++row) {
    const PassPlan::Row& planned = plan.rows[row];
    if (!planned.status.ok()) {
      results[row] = planned.status;
      continue;
    }
    RewardValues r;
    r.absolute = encoded.absolute[row];
    r.absolute_std = encoded.absolute_std.empty() ? 0.0f : encoded.absolute_std[row];
    if (planned.compared >= 0) {
      const Comparison& c = (*comparisons)[planned.compared];
      r.relative = RelativeReward(c.forward, c.backward, rule.tau);
      r.relative_p_forward = c.forward.better;
      r.relative_p_backward = c.backward.not_better;
      r.relative_std_forward = c.spread_forward;
      r.relative_std_backward = c.spread_backward;
    }
    const float* previous = planned.previous_absolute ? &*planned.previous_absolute : nullptr;
    r.absolute_term = AbsoluteTermOf(rule, r.absolute, previous);
    r.dual = DualReward(r.absolute_term, r.relative, rule.alpha);
    r.model_version = snapshot.version();
    results[row] = r;
  }
  return results;
}

}  // namespace ar3l::reward

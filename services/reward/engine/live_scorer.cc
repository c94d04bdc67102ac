#include "services/reward/engine/live_scorer.h"

#include <utility>

namespace ar3l::reward {

class LiveScorer::LivePass : public InferenceBatcher::Pass {
 public:
  LivePass(LiveScorer* scorer, std::vector<DecodedRequest*> requests)
      : scorer_(scorer), requests_(std::move(requests)) {
    std::vector<const uint8_t*> frames;
    for (const DecodedRequest* r : requests_) {
      frames.insert(frames.end(), r->frames.begin(), r->frames.end());
    }
    frame_count_ = frames.size();
    pixels_ = EncoderInput(frames.data(), frame_count_, scorer_->model_, scorer_->pool_);
    snapshot_ = scorer_->models_->Load();
    auto encoding =
        snapshot_->StartEncode(pixels_.data(), static_cast<int>(frame_count_), scorer_->pool_);
    if (encoding.ok()) {
      encoding_ = std::move(*encoding);
    } else {
      start_error_ = encoding.status();
    }
  }

  bool HelpOnce() override { return encoding_ != nullptr && encoding_->HelpOnce(); }
  bool PoolWorkDone() const override { return encoding_ == nullptr || encoding_->Finished(); }

  void Complete() override {
    if (encoding_ == nullptr) return FailAll(start_error_);
    StatusOr<EncodedFrames> encoded = encoding_->Finish();
    if (!encoded.ok()) return FailAll(encoded.status());
    // References under the streams lock, in arrival order (an env may appear several times);
    // the comparison heads and rules outside it.
    std::vector<const ObservationView*> rows;
    rows.reserve(frame_count_);
    for (const DecodedRequest* r : requests_) {
      for (size_t i : r->positions) rows.push_back(&(*r->request)[i]);
    }
    const PassPlan plan = scorer_->AdvanceEnvStreams(*encoded, rows);
    std::vector<StatusOr<RewardValues>> scored =
        ScoreRows(*snapshot_, scorer_->rule_, *encoded, plan);
    size_t row = 0;
    for (DecodedRequest* r : requests_) {
      for (size_t i : r->positions) r->results[i] = std::move(scored[row++]);
    }
  }

 private:
  void FailAll(const Status& status) {
    for (DecodedRequest* r : requests_) {
      for (size_t i : r->positions) r->results[i] = status;
    }
  }

  LiveScorer* const scorer_;
  const std::vector<DecodedRequest*> requests_;
  size_t frame_count_ = 0;     // of all requests
  std::vector<float> pixels_;  // [frames, 3, H, W], read by `encoding_` until it finishes
  std::shared_ptr<const RewardModels> snapshot_;
  std::unique_ptr<EncoderPass> encoding_;  // null when it could not start (start_error_: why)
  Status start_error_;
};

LiveScorer::LiveScorer(const SessionSettings& settings, const EngineLimits& limits,
                       const ModelSnapshot* models)
    : model_(settings.model),
      rule_(settings.rule),
      pool_(limits.compute_pool),
      models_(models),
      streams_(settings.rule.k, settings.model.ensemble_size * settings.model.embedding_dim,
               limits.max_envs_per_session) {}

std::unique_ptr<InferenceBatcher::Pass> LiveScorer::StartPass(
    std::vector<DecodedRequest*> requests) {
  return std::make_unique<LivePass>(this, std::move(requests));
}

PassPlan LiveScorer::AdvanceEnvStreams(const EncodedFrames& encoded,
                                       const std::vector<const ObservationView*>& rows) {
  MutexLock lock(&mu_);
  return AdvanceStreams(streams_, encoded, rows);
}

}  // namespace ar3l::reward

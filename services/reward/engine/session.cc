#include "services/reward/engine/session.h"

#include <utility>

namespace ar3l::reward {

Session::Session(std::string id, SessionSettings settings, storage::Database* db,
                 EngineLimits limits, UnixMsClock clock)
    : id_(std::move(id)),
      settings_(std::move(settings)),
      limits_(limits),
      trace_(limits.reward_trace, settings_.model.input_width, settings_.model.input_height),
      sampler_(NewReplayQuerySampler(id_, settings_, db, limits.decode, clock, &models_,
                                     limits.compute_pool)),
      scorer_(settings_, limits, &models_),
      trainer_(OnlineTrainer::Wiring{id_, &settings_, db, limits, std::move(clock), &models_,
                                     sampler_.get(), [this] { return frame_counters_.frames(); }}),
      batcher_(
          limits.max_inference_batch,
          [this](const std::vector<InferenceBatcher::Task*>& tasks) { return StartPass(tasks); }) {}

StatusOr<std::unique_ptr<Session>> Session::Open(std::string id, SessionSettings settings,
                                                 storage::Database* db, EngineLimits limits,
                                                 UnixMsClock clock) {
  AR3L_RETURN_IF_ERROR(settings.Validate());
  if (!clock) clock = SystemNowMs;
  std::unique_ptr<Session> session(
      new Session(std::move(id), std::move(settings), db, limits, std::move(clock)));
  AR3L_RETURN_IF_ERROR(session->trainer_.RestoreModels());
  auto stored_labels = db->labels().CountForSession(session->id_);  // stored before a restart
  if (!stored_labels.ok()) return stored_labels.status();
  session->frame_counters_.SetStoredLabels(static_cast<uint64_t>(*stored_labels));
  AR3L_RETURN_IF_ERROR(session->trainer_.LoadNewLabels());
  session->batcher_.Start("ar3l-infer");
  if (!session->settings_.frozen) session->trainer_.Start();
  return session;
}

Session::~Session() { (void)Shutdown(); }

std::vector<StatusOr<RewardValues>> Session::ComputeRewards(
    const std::vector<ObservationView>& batch) {
  return Collect(Submit(batch));
}

std::unique_ptr<Session::Pending> Session::Submit(const std::vector<ObservationView>& batch) {
  auto pending = std::make_unique<Pending>();
  pending->request = DecodeRequest(batch, settings_.model, limits_.decode);  // on this thread
  if (pending->size() != 0) batcher_.Schedule(pending.get());
  return pending;
}

std::vector<StatusOr<RewardValues>> Session::Collect(std::unique_ptr<Pending> pending) {
  pending->WaitUntilCompleted();
  RecordOutcomes(pending->request);
  return std::move(pending->request.results);
}

std::unique_ptr<InferenceBatcher::Pass> Session::StartPass(
    const std::vector<InferenceBatcher::Task*>& tasks) {
  std::vector<DecodedRequest*> requests;
  requests.reserve(tasks.size());
  for (InferenceBatcher::Task* task : tasks) {
    requests.push_back(&static_cast<Pending*>(task)->request);
  }
  return scorer_.StartPass(std::move(requests));
}

void Session::RecordOutcomes(const DecodedRequest& request) {
  double env_reward_sum = 0;
  uint64_t env_reward_frames = 0, rewarded = 0;
  size_t encoded = 0;  // request.positions is in request order
  for (size_t i = 0; i < request.results.size(); ++i) {
    const uint8_t* model_rgb = nullptr;
    if (encoded < request.positions.size() && request.positions[encoded] == i) {
      model_rgb = request.frames[encoded++];
    }
    if (!request.results[i].ok()) continue;
    ++rewarded;
    const ObservationView& obs = (*request.request)[i];
    if (obs.env_reward) {
      env_reward_sum += *obs.env_reward;
      ++env_reward_frames;
    }
    // Compression, off the inference thread.
    if (!settings_.frozen) sampler_->Admit(obs, *request.results[i], model_rgb);
    if (trace_.enabled()) {
      trace_.Record(obs.env_id, obs.episode_id, obs.step, *request.results[i], model_rgb);
    }
  }
  frame_counters_.CountRequest(rewarded, request.results.size() - rewarded, env_reward_sum,
                               env_reward_frames);
}

StatusOr<std::unique_ptr<Relabeler>> Session::StartRelabel(std::optional<uint64_t> min_version) {
  std::shared_ptr<const RewardModels> snapshot = models();
  if (min_version && snapshot->version() < *min_version) {
    return FailedPreconditionError("min_model_version: " + std::to_string(*min_version) +
                                   " is above session " + id_ + "'s newest model version " +
                                   std::to_string(snapshot->version()));
  }
  ++relabel_counters_->calls;
  return std::make_unique<Relabeler>(std::move(snapshot), settings_, limits_, relabel_counters_);
}

StatusOr<TrainingMetrics> Session::TrainNow(int updates, const std::function<bool()>& should_stop) {
  return trainer_.TrainNow(updates, should_stop);
}

StatusOr<uint64_t> Session::ImportCheckpoint(const std::string& bytes) {
  return trainer_.ImportCheckpoint(bytes);
}

void Session::NotifyLabels() { trainer_.NotifyLabels(); }

void Session::RequestStop() { trainer_.RequestStop(); }

void Session::CountUnusedLabel(bool duplicate) { frame_counters_.CountUnusedLabel(duplicate); }

Status Session::Shutdown() {
  std::call_once(shutdown_once_, [this] {
    batcher_.Stop();  // queued calls are still answered, new ones run inline
    shutdown_status_ = trainer_.Shutdown();
  });
  return shutdown_status_;
}

SessionCounters Session::counters() const {
  SessionCounters c;
  frame_counters_.AddCounters(&c);
  sampler_->AddCounters(&c);
  trainer_.AddCounters(&c);
  c.relabel_calls = relabel_counters_->calls.load();
  c.relabel_frames = relabel_counters_->frames.load();
  c.relabel_frame_errors = relabel_counters_->frame_errors.load();
  return c;
}

}  // namespace ar3l::reward

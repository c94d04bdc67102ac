#include "services/reward/engine/online_trainer.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <utility>

#include "common/log.h"
#include "common/thread_name.h"
#include "services/reward/engine/stored_frames.h"
#include "services/reward/trainer.h"

namespace ar3l::reward {
namespace {

constexpr int kLabelPage = 256;
constexpr auto kWorkerPeriod = std::chrono::milliseconds(50);
// Audit pairs per Evaluate call: bounds the float copies (64 pairs at 84x84: 11 MB).
constexpr size_t kAuditChunk = 64;

uint64_t SplitMix64(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

std::string Fixed(double value) {
  char text[32];
  std::snprintf(text, sizeof(text), "%.4f", value);
  return text;
}

}  // namespace

bool AuditSet::Holds(const storage::TrainingLabelRef& label, uint64_t seed, double fraction) {
  if (fraction <= 0) return false;
  // Query ids and inline label ids are separate sequences: the low bit keeps them apart.
  const uint64_t key =
      label.query_id ? uint64_t(*label.query_id) << 1 : (uint64_t(label.label_id) << 1) | 1;
  const double u = double(SplitMix64(SplitMix64(seed) ^ key) >> 11) * 0x1.0p-53;  // [0, 1)
  return u < fraction;
}

bool OnlineTrainer::Wake::WaitForRound(bool at_once) {
  MutexLock lock(&mu_);
  if (!at_once) {
    changed_.WaitFor(&mu_, kWorkerPeriod, [this] {
      mu_.AssertHeld();
      return stop_ || labels_pending_;
    });
  }
  if (stop_) return false;
  labels_pending_ = false;
  return true;
}

void OnlineTrainer::Wake::NotifyLabels() {
  MutexLock lock(&mu_);
  labels_pending_ = true;
  changed_.Signal();
}

void OnlineTrainer::Wake::RequestStop() {
  MutexLock lock(&mu_);
  stop_ = true;
  changed_.SignalAll();
}

bool OnlineTrainer::Wake::stop_requested() const {
  MutexLock lock(&mu_);
  return stop_;
}

OnlineTrainer::OnlineTrainer(Wiring wiring)
    : id_(std::move(wiring.session_id)),
      settings_(*wiring.settings),
      db_(wiring.db),
      limits_(wiring.limits),
      clock_(std::move(wiring.clock)),
      models_(wiring.models),
      sampler_(wiring.sampler),
      env_steps_(std::move(wiring.env_steps)),
      pair_schedule_(settings_.pairs_per_1000_steps),
      update_schedule_(settings_.updates_per_1000_steps) {}

OnlineTrainer::~OnlineTrainer() { (void)Shutdown(); }

Status OnlineTrainer::RestoreModels() {
  MutexLock lock(&mu_);
  auto checkpoint = db_->checkpoints().LoadLatest(id_);
  std::unique_ptr<RewardModels> models;
  if (checkpoint.ok()) {
    auto restored = RewardModels::Deserialize(checkpoint->blob, &settings_.model);
    if (!restored.ok()) {
      return DataLossError("session " + id_ + ": newest checkpoint (version " +
                           std::to_string(checkpoint->version) +
                           ") does not load: " + restored.status().message());
    }
    models = std::move(*restored);
    last_checkpoint_version_ = models->version();
  } else if (checkpoint.status().code() == StatusCode::kNotFound) {
    auto fresh = RewardModels::Create(settings_.model);
    if (!fresh.ok()) return fresh.status();
    models = std::move(*fresh);
  } else {
    return checkpoint.status();
  }
  auto trainer = PreferenceTrainer::FromModels(*models);
  if (!trainer.ok()) return trainer.status();
  trainer_ = std::move(*trainer);
  UseStoredTrainingFrames();
  models_->Publish(std::shared_ptr<const RewardModels>(std::move(models)));
  return Status::Ok();
}

Status OnlineTrainer::LoadNewLabels() {
  MutexLock lock(&mu_);
  return LoadNewLabelsLocked();
}

void OnlineTrainer::Start() {
  worker_ = std::thread([this] { WorkerLoop(); });
  NameThread(worker_, "ar3l-train");
}

void OnlineTrainer::NotifyLabels() { wake_.NotifyLabels(); }

void OnlineTrainer::RequestStop() { wake_.RequestStop(); }

void OnlineTrainer::WorkerLoop() {
  uint64_t backlog = 0;  // updates due by the schedule, not yet run
  while (wake_.WaitForRound(/*at_once=*/backlog != 0)) {
    MutexLock lock(&mu_);
    const uint64_t new_steps = TakeNewSteps();
    SampleDueQueries(new_steps);
    LoadNewLabelsOrWarn();
    backlog = RunDueUpdates(new_steps, backlog);
  }
}

uint64_t OnlineTrainer::TakeNewSteps() {
  const uint64_t steps = env_steps_();
  const uint64_t new_steps = steps - steps_seen_;
  steps_seen_ = steps;
  return new_steps;
}

void OnlineTrainer::SampleDueQueries(uint64_t new_steps) {
  if (Status s = sampler_->SampleQueries(pair_schedule_.AddSteps(new_steps)); !s.ok()) {
    Warn("sample_queries", s);
  }
}

void OnlineTrainer::LoadNewLabelsOrWarn() {
  if (Status s = LoadNewLabelsLocked(); !s.ok()) Warn("load_labels", s);
}

uint64_t OnlineTrainer::RunDueUpdates(uint64_t new_steps, uint64_t backlog) {
  const uint64_t due = update_schedule_.AddSteps(new_steps);
  // Updates are owed only while labels exist; before the first label they lapse.
  if (trainer_->pair_count() == 0) return backlog;
  // On a busy CPU the schedule can outrun training; a bounded backlog keeps the trainer from
  // chasing an ever-growing debt (what it cannot run is dropped, not deferred forever).
  const uint64_t owed = backlog + due;
  backlog = std::min<uint64_t>(owed, limits_.max_update_backlog);
  train_updates_dropped_ += owed - backlog;
  const uint64_t now = std::min<uint64_t>(backlog, limits_.max_train_updates_per_round);
  if (now == 0) return backlog;
  backlog -= now;
  // A round stops between updates once a stop is asked for, so it never holds shutdown up.
  if (Status s = TrainAndPublish(
          static_cast<int>(now), [this] { return wake_.stop_requested(); },
          /*audit_now=*/false);
      !s.ok()) {
    Warn("train", s);
  }
  return backlog;
}

Status OnlineTrainer::LoadNewLabelsLocked() {
  // Ids and labels only: the frames are read when a minibatch needs them (LoadTrainingFrame).
  for (;;) {
    auto page = db_->labels().ListTrainingRefs(id_, last_label_id_, kLabelPage);
    if (!page.ok()) return page.status();
    for (const storage::TrainingLabelRef& ref : *page) {
      last_label_id_ = ref.label_id;
      AR3L_RETURN_IF_ERROR(AddLabel(ref));
    }
    if (page->size() < static_cast<size_t>(kLabelPage)) return Status::Ok();
  }
}

Status OnlineTrainer::AddLabel(const storage::TrainingLabelRef& ref) {
  if (ref.overrules_label_id) {
    // A human overrule: the pair keeps its place (training set or audit set, decided by its
    // query id as for the label it overrules) and takes the overrule's label.
    ++labels_overruled_;
    if (AuditSet::Holds(ref, settings_.model.seed, settings_.audit_fraction)) {
      for (AuditPair& pair : audit_) {
        if (pair.first_frame_id == ref.first_frame_id &&
            pair.second_frame_id == ref.second_frame_id) {
          pair.label = ref.label;
          ++audit_revision_;
        }
      }
      return Status::Ok();
    }
    return trainer_->RelabelStoredPair(ref.first_frame_id, ref.second_frame_id, ref.label).status();
  }
  if (ref.first_ground_truth && ref.second_ground_truth &&
      *ref.first_ground_truth != *ref.second_ground_truth) {
    const int truth = *ref.second_ground_truth > *ref.first_ground_truth ? 1 : 0;
    ++labels_with_ground_truth_;
    if (ref.label == truth) ++labels_agreeing_ground_truth_;
  }
  if (!AuditSet::Holds(ref, settings_.model.seed, settings_.audit_fraction)) {
    AR3L_RETURN_IF_ERROR(
        trainer_->AddStoredPair(ref.first_frame_id, ref.second_frame_id, ref.label));
    ++labels_loaded_;
    return Status::Ok();
  }
  const ModelConfig& mc = settings_.model;
  AuditPair pair;
  pair.label = ref.label;
  pair.first_frame_id = ref.first_frame_id;
  pair.second_frame_id = ref.second_frame_id;
  pair.first.resize(3ull * mc.input_height * mc.input_width);
  pair.second.resize(pair.first.size());
  // A frame that does not load (a damaged row; LoadTrainingFrame warns) leaves the pair out.
  if (!LoadTrainingFrame(ref.first_frame_id, pair.first.data()).ok() ||
      !LoadTrainingFrame(ref.second_frame_id, pair.second.data()).ok()) {
    return Status::Ok();
  }
  audit_.push_back(std::move(pair));
  if (audit_.size() > kMaxAuditPairs) audit_.pop_front();
  ++audit_revision_;
  ++labels_audit_;
  return Status::Ok();
}

void OnlineTrainer::ResetLoadedLabels() {
  labels_loaded_ = 0;
  labels_audit_ = 0;
  labels_with_ground_truth_ = 0;
  labels_agreeing_ground_truth_ = 0;
  audit_.clear();
  ++audit_revision_;
  updates_since_audit_ = 0;
}

bool OnlineTrainer::AuditDue() const {
  if (audit_.empty()) return false;
  const uint64_t pairs = audit_.size();
  const uint64_t batch = static_cast<uint64_t>(std::max(1, settings_.model.batch_size));
  const uint64_t interval = std::max<uint64_t>(1, (4 * pairs + 3 * batch - 1) / (3 * batch));
  return updates_since_audit_ >= interval;
}

StatusOr<PairAccuracy> OnlineTrainer::MeasureOnAudit(const RewardModels& models) {
  const size_t floats = size_t(models.frame_floats());
  std::vector<float> first, second;
  std::vector<int> labels;
  int64_t absolute_correct = 0, relative_correct = 0;
  PairAccuracy total;
  for (size_t start = 0; start < audit_.size(); start += kAuditChunk) {
    const size_t n = std::min(kAuditChunk, audit_.size() - start);
    first.resize(n * floats);
    second.resize(n * floats);
    labels.resize(n);
    for (size_t i = 0; i < n; ++i) {
      const AuditPair& pair = audit_[start + i];
      std::transform(pair.first.begin(), pair.first.end(), first.begin() + i * floats,
                     [](uint8_t v) { return float(v) / 255.0f; });
      std::transform(pair.second.begin(), pair.second.end(), second.begin() + i * floats,
                     [](uint8_t v) { return float(v) / 255.0f; });
      labels[i] = pair.label;
    }
    AR3L_ASSIGN_OR_RETURN(PairAccuracy chunk, models.Evaluate(first.data(), second.data(),
                                                              labels.data(), static_cast<int>(n)));
    absolute_correct += std::llround(chunk.absolute * chunk.absolute_pairs);
    relative_correct += std::llround(chunk.relative * chunk.relative_pairs);
    total.absolute_pairs += chunk.absolute_pairs;
    total.relative_pairs += chunk.relative_pairs;
  }
  if (total.absolute_pairs > 0) total.absolute = double(absolute_correct) / total.absolute_pairs;
  if (total.relative_pairs > 0) total.relative = double(relative_correct) / total.relative_pairs;
  return total;
}

StatusOr<bool> OnlineTrainer::PassesGate(const RewardModels& candidate) {
  if (audit_.size() < kGateMinAuditPairs) return true;
  const std::shared_ptr<const RewardModels> serving = models_->Load();
  if (!serving_audit_ || serving_audit_->version != serving->version() ||
      serving_audit_->audit_revision != audit_revision_) {
    AR3L_ASSIGN_OR_RETURN(PairAccuracy accuracy, MeasureOnAudit(*serving));
    serving_audit_ = ServingAudit{serving->version(), audit_revision_, accuracy};
  }
  const PairAccuracy& was = serving_audit_->accuracy;
  const TrainingMetrics& now = candidate.metrics();
  const double margin = settings_.promotion_margin;
  // The absolute model is judged only when the audit set has decisive (0/1) labels.
  const bool absolute_worse =
      was.absolute_pairs > 0 && now.audit_absolute_accuracy < was.absolute - margin;
  const bool relative_worse = now.audit_relative_accuracy < was.relative - margin;
  const bool promote = !absolute_worse && !relative_worse;
  ++(promote ? snapshots_promoted_ : snapshots_refused_);
  LogEvent(
      "reward-server", promote ? "info" : "warning",
      promote ? "snapshot_promoted" : "snapshot_refused",
      "\"session\":" + JsonQuoted(id_) + ",\"version\":" + std::to_string(candidate.version()) +
          ",\"serving_version\":" + std::to_string(serving->version()) +
          ",\"audit_pairs\":" + std::to_string(audit_.size()) +
          ",\"absolute_accuracy\":" + Fixed(now.audit_absolute_accuracy) +
          ",\"serving_absolute_accuracy\":" + Fixed(was.absolute) +
          ",\"relative_accuracy\":" + Fixed(now.audit_relative_accuracy) +
          ",\"serving_relative_accuracy\":" + Fixed(was.relative) + ",\"margin\":" + Fixed(margin));
  if (promote) {
    serving_audit_ =
        ServingAudit{candidate.version(), audit_revision_,
                     PairAccuracy{now.audit_absolute_accuracy, now.audit_relative_accuracy,
                                  was.absolute_pairs, was.relative_pairs}};
  }
  return promote;
}

void OnlineTrainer::UseStoredTrainingFrames() {
  trainer_->UseStoredFrames(limits_.training_frame_cache_bytes,
                            [this](int64_t frame_id, uint8_t* chw) {
                              mu_.AssertHeld();  // the trainer loads frames inside Train only
                              return LoadTrainingFrame(frame_id, chw);
                            });
}

Status OnlineTrainer::LoadTrainingFrame(int64_t frame_id, uint8_t* chw) {
  const ModelConfig& mc = settings_.model;
  auto stored = db_->frames().Get(frame_id);
  Status loaded = stored.status();
  if (loaded.ok()) {
    training_frame_floats_.resize(3ull * mc.input_height * mc.input_width);
    loaded = PrepareFrame(ViewOf(stored->frame), limits_.decode, mc.input_width, mc.input_height,
                          training_frame_floats_.data());
  }
  if (!loaded.ok()) {  // validated at ingestion; only a damaged row gets here
    Warn("label_frames", loaded);
    return loaded;
  }
  std::transform(training_frame_floats_.begin(), training_frame_floats_.end(), chw, QuantizePixel);
  return Status::Ok();
}

Status OnlineTrainer::TrainAndPublish(int updates, const std::function<bool()>& should_stop,
                                      bool audit_now) {
  const uint64_t before = trainer_->metrics().updates;
  auto metrics = trainer_->Train(updates, limits_.compute_pool, should_stop);
  if (!metrics.ok()) return metrics.status();
  const uint64_t done = metrics->updates - before;
  if (done == 0) return Status::Ok();  // stopped before the first: nothing new
  train_updates_ += done;
  updates_since_audit_ += done;
  const bool measure = !audit_.empty() && (audit_now || AuditDue());
  // Under the gate only measured snapshots are published: the others are not even copied.
  if (settings_.promotion_gate && !measure && !audit_.empty()) return Status::Ok();
  std::unique_ptr<RewardModels> snapshot = trainer_->Snapshot();
  if (measure) {
    AR3L_ASSIGN_OR_RETURN(PairAccuracy audit, MeasureOnAudit(*snapshot));
    snapshot->RecordAudit(audit);
    updates_since_audit_ = 0;
    if (settings_.promotion_gate) {
      AR3L_ASSIGN_OR_RETURN(bool promote, PassesGate(*snapshot));
      if (!promote) return Status::Ok();
    }
  }
  return Publish(std::move(snapshot));
}

Status OnlineTrainer::Publish(std::unique_ptr<RewardModels> models) {
  const uint64_t version = models->version();
  std::shared_ptr<const RewardModels> snapshot(std::move(models));
  models_->Publish(snapshot);  // readers switch at their next call
  TimelinePoint point;
  point.version = version;
  point.unix_ms = clock_();
  point.labels_loaded = labels_loaded_.load();
  if (auto counts = db_->queries().CountByStatus(id_); counts.ok()) {
    point.queries_pending = counts->pending;
  }
  point.metrics = snapshot->metrics();
  {
    MutexLock lock(&timeline_mu_);
    timeline_.push_back(std::move(point));
    if (timeline_.size() > kMaxTimelinePoints) timeline_.pop_front();
  }
  AR3L_RETURN_IF_ERROR(db_->sessions().SetModelVersion(id_, static_cast<int64_t>(version)));
  if (version >= last_checkpoint_version_ + settings_.checkpoint_every_versions) {
    return Checkpoint(*snapshot);
  }
  return Status::Ok();
}

Status OnlineTrainer::Checkpoint(const RewardModels& models) {
  auto bytes = models.Serialize();
  if (!bytes.ok()) return bytes.status();
  Status saved = db_->checkpoints().Save(id_, static_cast<int64_t>(models.version()), *bytes,
                                         models.metrics().ToJson(), clock_());
  if (!saved.ok() && saved.code() != StatusCode::kAlreadyExists) return saved;
  last_checkpoint_version_ = models.version();
  auto pruned = db_->checkpoints().Prune(id_, static_cast<int>(settings_.keep_checkpoints));
  return pruned.ok() ? Status::Ok() : pruned.status();
}

StatusOr<TrainingMetrics> OnlineTrainer::TrainNow(int updates,
                                                  const std::function<bool()>& should_stop) {
  if (settings_.frozen)
    return FailedPreconditionError("session " + id_ + " is frozen (inference only)");
  if (updates < 1 || updates > 100000) {
    return InvalidArgumentError("updates: " + std::to_string(updates) + " is outside 1..100000");
  }
  MutexLock lock(&mu_);
  AR3L_RETURN_IF_ERROR(LoadNewLabelsLocked());
  if (trainer_->pair_count() == 0) {
    return FailedPreconditionError(
        "session " + id_ + " has no labels to train on yet" +
        (labels_audit_ != 0
             ? " (" + std::to_string(labels_audit_.load()) + " held out as the audit set)"
             : std::string()));
  }
  const uint64_t before = trainer_->metrics().updates;
  AR3L_RETURN_IF_ERROR(TrainAndPublish(updates, should_stop, /*audit_now=*/true));
  const std::shared_ptr<const RewardModels> snapshot = models_->Load();
  if (snapshot->version() > last_checkpoint_version_) AR3L_RETURN_IF_ERROR(Checkpoint(*snapshot));
  const uint64_t done = trainer_->metrics().updates - before;
  if (done < static_cast<uint64_t>(updates)) {
    return CancelledError("Train stopped after " + std::to_string(done) + " of " +
                          std::to_string(updates) + " updates (model version " +
                          std::to_string(snapshot->version()) + ", checkpointed)");
  }
  return snapshot->metrics();
}

StatusOr<uint64_t> OnlineTrainer::ImportCheckpoint(const std::string& bytes) {
  auto imported = RewardModels::Deserialize(bytes, &settings_.model);
  if (!imported.ok()) return imported.status();
  MutexLock lock(&mu_);
  auto trainer = PreferenceTrainer::FromModels(**imported);
  if (!trainer.ok()) return trainer.status();
  (*trainer)->SetVersionAtLeast(models_->Load()->version());
  trainer_ = std::move(*trainer);
  UseStoredTrainingFrames();
  last_label_id_ = 0;  // the new trainer starts with no pairs: reload every label
  ResetLoadedLabels();
  AR3L_RETURN_IF_ERROR(LoadNewLabelsLocked());
  auto snapshot = trainer_->Snapshot();
  const uint64_t version = snapshot->version();
  AR3L_RETURN_IF_ERROR(Checkpoint(*snapshot));
  AR3L_RETURN_IF_ERROR(Publish(std::move(snapshot)));
  return version;
}

Status OnlineTrainer::Shutdown() {
  std::call_once(shutdown_once_, [this] {
    wake_.RequestStop();
    if (worker_.joinable()) worker_.join();
    MutexLock lock(&mu_);
    // No models when RestoreModels failed (e.g. an unreadable newest checkpoint): nothing to
    // save, and this runs from the destructor of the session Open gives up on.
    const std::shared_ptr<const RewardModels> snapshot = models_->Load();
    if (snapshot != nullptr && snapshot->version() > last_checkpoint_version_)
      shutdown_status_ = Checkpoint(*snapshot);
  });
  return shutdown_status_;
}

void OnlineTrainer::AddCounters(SessionCounters* c) const {
  c->labels_loaded = labels_loaded_.load();
  c->train_updates = train_updates_.load();
  c->train_updates_dropped = train_updates_dropped_.load();
  c->labels_audit = labels_audit_.load();
  c->labels_with_ground_truth = labels_with_ground_truth_.load();
  c->labels_agreeing_ground_truth = labels_agreeing_ground_truth_.load();
  c->snapshots_promoted = snapshots_promoted_.load();
  c->snapshots_refused = snapshots_refused_.load();
  c->labels_overruled = labels_overruled_.load();
}

std::vector<TimelinePoint> OnlineTrainer::Timeline() const {
  MutexLock lock(&timeline_mu_);
  return {timeline_.begin(), timeline_.end()};
}

void OnlineTrainer::Warn(const std::string& event, const Status& status) const {
  LogEvent("reward-server", "warning", event,
           "\"session\":" + JsonQuoted(id_) + ",\"error\":" + JsonQuoted(status.ToString()));
}

}  // namespace ar3l::reward

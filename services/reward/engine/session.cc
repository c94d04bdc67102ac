#include "services/reward/engine/session.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <iterator>

#include "common/thread_name.h"
#include "services/reward/engine/stored_frames.h"
#include "services/reward/trainer.h"

namespace ar3l::reward {
namespace {

constexpr int kLabelPage = 256;
constexpr int kSampleAttempts = 8;
constexpr auto kWorkerPeriod = std::chrono::milliseconds(50);

void LogWarning(const std::string& session, const std::string& what, const Status& status) {
  std::fprintf(stderr,
               "{\"level\":\"warning\",\"session\":\"%s\",\"event\":\"%s\",\"error\":\"%s\"}\n",
               session.c_str(), what.c_str(), status.ToString().c_str());
}

}  // namespace

int64_t SystemNowMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

Session::Session(std::string id, SessionSettings settings, storage::Database* db,
                 EngineLimits limits, Clock clock)
    : id_(std::move(id)),
      settings_(std::move(settings)),
      db_(db),
      limits_(limits),
      clock_(clock ? std::move(clock) : Clock(SystemNowMs)),
      streams_(settings_.rule.k, settings_.model.ensemble_size * settings_.model.embedding_dim,
               limits.max_envs_per_session),
      replay_(settings_.replay_episodes, settings_.replay_bytes),
      replay_rng_(settings_.model.seed * 31 + 1),
      pair_schedule_(settings_.pairs_per_1000_steps),
      update_schedule_(settings_.updates_per_1000_steps),
      sample_rng_(settings_.model.seed * 31 + 2) {}

StatusOr<std::unique_ptr<Session>> Session::Open(std::string id, SessionSettings settings,
                                                 storage::Database* db, EngineLimits limits,
                                                 Clock clock) {
  AR3L_RETURN_IF_ERROR(settings.Validate());
  std::unique_ptr<Session> session(
      new Session(std::move(id), std::move(settings), db, limits, std::move(clock)));
  AR3L_RETURN_IF_ERROR(session->Restore());
  session->inference_ = std::thread([s = session.get()] { s->InferenceLoop(); });
  NameThread(session->inference_, "ar3l-infer");
  if (!session->settings_.frozen) {
    session->worker_ = std::thread([s = session.get()] { s->WorkerLoop(); });
    NameThread(session->worker_, "ar3l-train");
  }
  return session;
}

Session::~Session() { (void)Shutdown(); }

Status Session::Restore() {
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
  std::atomic_store(&models_, std::shared_ptr<const RewardModels>(std::move(models)));
  auto stored_labels = db_->labels().CountForSession(id_);  // labels stored before a restart
  if (!stored_labels.ok()) return stored_labels.status();
  labels_stored_ = static_cast<uint64_t>(*stored_labels);
  std::lock_guard<std::mutex> lock(trainer_mutex_);
  return LoadNewLabels();
}

std::vector<StatusOr<RewardValues>> Session::ComputeRewards(
    const std::vector<ObservationView>& batch) {
  return Collect(Submit(batch));
}

std::unique_ptr<Session::Pending> Session::Submit(const std::vector<ObservationView>& batch) {
  auto pending = std::make_unique<Pending>();
  pending->prepared =
      PrepareBatch(batch, settings_.model, limits_.decode);  // decoding runs on the caller's thread
  if (pending->prepared.valid.empty()) return pending;
  pending->done_future = pending->done.get_future();
  {
    std::lock_guard<std::mutex> lock(jobs_mutex_);
    if (!jobs_stop_) {
      jobs_.push_back(pending.get());
      jobs_wake_.notify_one();
      return pending;
    }
  }
  Infer({&pending->prepared});  // shutting down: no batcher any more
  pending->done.set_value();
  return pending;
}

std::vector<StatusOr<RewardValues>> Session::Collect(std::unique_ptr<Pending> pending) {
  if (pending->done_future.valid()) pending->done_future.wait();
  Finish(pending->prepared);
  return std::move(pending->prepared.results);
}

std::vector<Session::Pending*> Session::TakeJobs(bool wait) {
  std::vector<Pending*> jobs;
  std::unique_lock<std::mutex> lock(jobs_mutex_);
  if (wait) jobs_wake_.wait(lock, [&] { return jobs_stop_ || !jobs_.empty(); });
  // Everything queued, up to the batch cap: concurrent streams share one encoder pass.
  size_t frames = 0;
  while (!jobs_.empty() && (jobs.empty() || frames + jobs_.front()->prepared.valid.size() <=
                                                limits_.max_inference_batch)) {
    frames += jobs_.front()->prepared.valid.size();
    jobs.push_back(jobs_.front());
    jobs_.pop_front();
  }
  return jobs;
}

void Session::InferenceLoop() {
  // Passes overlap by one. Once this thread has run its share of a pass's members, it takes
  // what is queued, packs it and hands its members to the pool; it works on those until the
  // helpers have finished the first pass's last members, then finishes the first pass (rings,
  // comparison heads, answers) while the helpers go on with the second. Passes finish in
  // order, so ring updates stay in Submit order. With 4 synchronous streams x 16 envs this
  // gave ~7% more frames/s (docs/benchmarks.md).
  std::unique_ptr<Pass> current;
  for (;;) {
    std::vector<Pending*> jobs = TakeJobs(/*wait=*/current == nullptr);
    if (jobs.empty() && current == nullptr) return;  // stopping, and nothing left to answer
    std::unique_ptr<Pass> next;
    if (!jobs.empty()) {
      std::vector<PreparedBatch*> batches;
      for (Pending* job : jobs) batches.push_back(&job->prepared);
      next = StartPass(std::move(batches));
      next->jobs = std::move(jobs);
    }
    if (current != nullptr) {
      if (current->encoding != nullptr && next != nullptr && next->encoding != nullptr) {
        while (!current->encoding->Finished() && next->encoding->HelpOnce()) {
        }
      }
      FinishPass(*current);
      for (Pending* job : current->jobs) job->done.set_value();
    }
    if (next != nullptr && next->encoding != nullptr) next->encoding->Help();
    current = std::move(next);
  }
}

void Session::Infer(const std::vector<PreparedBatch*>& batches) {
  std::unique_ptr<Pass> pass = StartPass(batches);
  if (pass->encoding != nullptr) pass->encoding->Help();
  FinishPass(*pass);
}

std::unique_ptr<Session::Pass> Session::StartPass(std::vector<PreparedBatch*> batches) {
  auto pass = std::make_unique<Pass>();
  pass->batches = std::move(batches);
  for (const PreparedBatch* b : pass->batches) pass->frames += b->valid.size();
  pass->pixels = EncoderInput(pass->batches, settings_.model,
                              limits_.compute_pool);  // the batches' frames in order
  pass->snapshot = models();
  auto encoding = pass->snapshot->StartEncode(pass->pixels.data(), static_cast<int>(pass->frames),
                                              limits_.compute_pool);
  if (encoding.ok()) {
    pass->encoding = std::move(*encoding);
  } else {
    pass->start_error = encoding.status();
  }
  return pass;
}

void Session::FinishPass(Pass& pass) {
  const std::vector<PreparedBatch*>& batches = pass.batches;
  const size_t frames = pass.frames;
  const std::shared_ptr<const RewardModels>& snapshot = pass.snapshot;
  auto fail_all = [&](const Status& status) {
    for (PreparedBatch* b : batches) {
      for (size_t i : b->valid) b->results[i] = status;
    }
  };
  if (pass.encoding == nullptr) return fail_all(pass.start_error);
  auto encoded = pass.encoding->Finish();
  if (!encoded.ok()) return fail_all(encoded.status());

  // References under the streams lock, in arrival order (an env may appear several times);
  // the comparison heads and rules outside it.
  std::vector<const ObservationView*> rows;
  rows.reserve(frames);
  for (PreparedBatch* b : batches) {
    for (size_t i : b->valid) rows.push_back(&(*b->batch)[i]);
  }
  PassPlan plan;
  {
    std::lock_guard<std::mutex> lock(streams_mutex_);
    plan = AdvanceStreams(streams_, *encoded, rows);
  }
  std::vector<StatusOr<RewardValues>> scored = ScoreRows(*snapshot, settings_.rule, *encoded, plan);
  size_t row = 0;
  for (PreparedBatch* b : batches) {
    for (size_t i : b->valid) b->results[i] = std::move(scored[row++]);
  }
}

void Session::Finish(PreparedBatch& prepared) {
  double env_reward_sum = 0;
  uint64_t env_reward_frames = 0, accepted = 0;
  for (size_t i = 0; i < prepared.results.size(); ++i) {
    if (!prepared.results[i].ok()) continue;
    ++accepted;
    const ObservationView& obs = (*prepared.batch)[i];
    if (obs.env_reward) {
      env_reward_sum += *obs.env_reward;
      ++env_reward_frames;
    }
    if (!settings_.frozen) KeepForReplay(obs, nullptr);  // compression, off the inference thread
  }
  if (env_reward_frames != 0) {
    std::lock_guard<std::mutex> lock(env_reward_mutex_);
    env_reward_sum_ += env_reward_sum;
    env_reward_frames_ += env_reward_frames;
  }
  frames_ += accepted;
  frame_errors_ += prepared.results.size() - accepted;
}

void Session::KeepForReplay(const ObservationView& obs, const cv::Mat*) {
  {
    std::lock_guard<std::mutex> lock(replay_mutex_);
    if (std::uniform_real_distribution<double>(0, 1)(replay_rng_) >=
        settings_.replay_keep_fraction) {
      return;
    }
  }
  ReplayFrame frame;
  frame.env_id = std::string(obs.env_id);
  frame.episode_id = std::string(obs.episode_id);
  frame.step = obs.step;
  frame.ground_truth = obs.ground_truth;
  if (obs.frame.encoding == ImageEncoding::kRawRgb8) {
    // Raw frames are compressed once, already as and at the size the VLM will see them (a PNG
    // of a 256x256 render costs ~1.4 ms here, a JPEG ~0.3 ms: replay_keep_fraction bounds it).
    const cv::Mat rgb(static_cast<int>(obs.frame.height), static_cast<int>(obs.frame.width),
                      CV_8UC3, const_cast<uint8_t*>(obs.frame.data));
    const ImageEncoding encoding =
        settings_.query_image_jpeg ? ImageEncoding::kJpeg : ImageEncoding::kPng;
    auto encoded = EncodeRgb(rgb, encoding, static_cast<int>(settings_.query_image_jpeg_quality),
                             settings_.query_image_max_side);
    if (!encoded.ok()) return;
    frame.encoding = encoding;
    frame.data = std::move(*encoded);
  } else {
    frame.encoding = obs.frame.encoding;  // already compressed: kept as sent
    frame.data.assign(reinterpret_cast<const char*>(obs.frame.data), obs.frame.size);
  }
  auto size = ProbeImageSize(reinterpret_cast<const uint8_t*>(frame.data.data()), frame.data.size(),
                             frame.encoding);
  if (!size.ok()) return;
  frame.width = size->width;
  frame.height = size->height;
  std::lock_guard<std::mutex> lock(replay_mutex_);
  replay_.Add(std::move(frame));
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

void Session::CountUnusedLabel(bool duplicate) {
  (duplicate ? labels_duplicate_ : labels_rejected_).fetch_add(1);
}

void Session::NotifyLabels() {
  std::lock_guard<std::mutex> lock(wake_mutex_);
  labels_pending_ = true;
  wake_.notify_one();
}

void Session::WorkerLoop() {
  // A round stops between updates once Shutdown is asked for, so it never holds shutdown up.
  auto stopping = [this] {
    std::lock_guard<std::mutex> lock(wake_mutex_);
    return stop_;
  };
  for (;;) {
    {
      std::unique_lock<std::mutex> lock(wake_mutex_);
      if (pending_updates_ == 0) {
        wake_.wait_for(lock, kWorkerPeriod, [&] { return stop_ || labels_pending_; });
      }
      if (stop_) return;
      labels_pending_ = false;
    }
    std::lock_guard<std::mutex> lock(trainer_mutex_);
    const uint64_t steps = frames_.load();
    const uint64_t new_steps = steps - steps_seen_by_worker_;
    steps_seen_by_worker_ = steps;
    if (Status s = SampleQueries(pair_schedule_.AddSteps(new_steps)); !s.ok()) {
      LogWarning(id_, "sample_queries", s);
    }
    if (Status s = LoadNewLabels(); !s.ok()) LogWarning(id_, "load_labels", s);
    const uint64_t due = update_schedule_.AddSteps(new_steps);
    // Updates are owed only while labels exist; before the first label they lapse.
    if (trainer_->pair_count() == 0) continue;
    // On a busy CPU the schedule can outrun training; a bounded backlog keeps the trainer from
    // chasing an ever-growing debt (what it cannot run is dropped, not deferred forever).
    const uint64_t owed = pending_updates_ + due;
    pending_updates_ = std::min<uint64_t>(owed, limits_.max_update_backlog);
    train_updates_dropped_ += owed - pending_updates_;
    const uint64_t now = std::min<uint64_t>(pending_updates_, limits_.max_train_updates_per_round);
    if (now == 0) continue;
    pending_updates_ -= now;
    if (Status s = TrainAndPublish(static_cast<int>(now), stopping); !s.ok()) {
      LogWarning(id_, "train", s);
    }
  }
}

Status Session::SampleQueries(uint64_t pairs) {
  for (uint64_t p = 0; p < pairs; ++p) {
    for (int attempt = 0; attempt < kSampleAttempts; ++attempt) {
      ReplayFrame first, second;
      {
        std::lock_guard<std::mutex> lock(replay_mutex_);
        const ReplayFrame* x = replay_.SampleUniform(sample_rng_);
        const ReplayFrame* y = replay_.SampleUniform(sample_rng_);
        if (x == nullptr || x == y) continue;
        first = *x;
        second = *y;
      }
      // At 8 bits per channel, an L2 distance below 1e-3 on [0, 1] pixels means identical
      // pixels (one level of one channel is already 0.0039), so identical bytes of what the
      // VLM would see is the test, with no decoding on this path.
      if (first.data == second.data) continue;

      std::vector<storage::Frame> frames;
      for (ReplayFrame* f : {&first, &second}) {
        storage::Frame out{f->env_id,
                           f->episode_id,
                           static_cast<int64_t>(f->step),
                           ToStorage(f->encoding),
                           static_cast<int>(f->width),
                           static_cast<int>(f->height),
                           std::move(f->data),
                           f->ground_truth};
        const uint32_t max_side = settings_.query_image_max_side;
        if (max_side != 0 && std::max(f->width, f->height) > max_side) {  // shrink for the VLM
          auto rgb = DecodeRgb(ViewOf(out), limits_.decode);
          if (!rgb.ok()) break;
          const ImageEncoding encoding =
              settings_.query_image_jpeg ? ImageEncoding::kJpeg : ImageEncoding::kPng;
          auto encoded = EncodeRgb(*rgb, encoding,
                                   static_cast<int>(settings_.query_image_jpeg_quality), max_side);
          if (!encoded.ok()) break;
          auto size = ProbeImageSize(reinterpret_cast<const uint8_t*>(encoded->data()),
                                     encoded->size(), encoding);
          if (!size.ok()) break;
          out.encoding = ToStorage(encoding);
          out.data = std::move(*encoded);
          out.width = static_cast<int>(size->width);
          out.height = static_cast<int>(size->height);
        }
        frames.push_back(std::move(out));
      }
      if (frames.size() != 2) continue;
      auto query = db_->queries().CreateWithFrames(id_, frames[0], frames[1], clock_());
      if (!query.ok()) return query.status();
      ++queries_sampled_;
      break;
    }
  }
  return Status::Ok();
}

Status Session::LoadNewLabels() {
  // Ids and labels only: the frames are read when a minibatch needs them (LoadTrainingFrame).
  for (;;) {
    auto page = db_->labels().ListTrainingRefs(id_, last_label_id_, kLabelPage);
    if (!page.ok()) return page.status();
    for (const storage::TrainingLabelRef& ref : *page) {
      last_label_id_ = ref.label_id;
      AR3L_RETURN_IF_ERROR(
          trainer_->AddStoredPair(ref.first_frame_id, ref.second_frame_id, ref.label));
      ++labels_loaded_;
    }
    if (page->size() < static_cast<size_t>(kLabelPage)) return Status::Ok();
  }
}

void Session::UseStoredTrainingFrames() {
  trainer_->UseStoredFrames(
      limits_.training_frame_cache_bytes,
      [this](int64_t frame_id, uint8_t* chw) { return LoadTrainingFrame(frame_id, chw); });
}

Status Session::LoadTrainingFrame(int64_t frame_id, uint8_t* chw) {
  const ModelConfig& mc = settings_.model;
  auto stored = db_->frames().Get(frame_id);
  Status prepared = stored.status();
  if (prepared.ok()) {
    training_frame_floats_.resize(3ull * mc.input_height * mc.input_width);
    prepared = PrepareFrame(ViewOf(stored->frame), limits_.decode, mc.input_width, mc.input_height,
                            training_frame_floats_.data());
  }
  if (!prepared.ok()) {  // validated at ingestion; only a damaged row gets here
    LogWarning(id_, "label_frames", prepared);
    return prepared;
  }
  std::transform(training_frame_floats_.begin(), training_frame_floats_.end(), chw, QuantizePixel);
  return Status::Ok();
}

Status Session::TrainAndPublish(int updates, const std::function<bool()>& should_stop) {
  const uint64_t before = trainer_->metrics().updates;
  auto metrics = trainer_->Train(updates, limits_.compute_pool, should_stop);
  if (!metrics.ok()) return metrics.status();
  const uint64_t done = metrics->updates - before;
  if (done == 0) return Status::Ok();  // stopped before the first: nothing new
  train_updates_ += done;
  return Publish(trainer_->Snapshot());
}

Status Session::Publish(std::unique_ptr<RewardModels> models) {
  const uint64_t version = models->version();
  std::shared_ptr<const RewardModels> snapshot(std::move(models));
  std::atomic_store(&models_, snapshot);  // readers switch at their next call
  AR3L_RETURN_IF_ERROR(db_->sessions().SetModelVersion(id_, static_cast<int64_t>(version)));
  if (version >= last_checkpoint_version_ + settings_.checkpoint_every_versions) {
    return Checkpoint(*snapshot);
  }
  return Status::Ok();
}

Status Session::Checkpoint(const RewardModels& models) {
  auto bytes = models.Serialize();
  if (!bytes.ok()) return bytes.status();
  Status saved = db_->checkpoints().Save(id_, static_cast<int64_t>(models.version()), *bytes,
                                         models.metrics().ToJson(), clock_());
  if (!saved.ok() && saved.code() != StatusCode::kAlreadyExists) return saved;
  last_checkpoint_version_ = models.version();
  auto pruned = db_->checkpoints().Prune(id_, static_cast<int>(settings_.keep_checkpoints));
  return pruned.ok() ? Status::Ok() : pruned.status();
}

StatusOr<TrainingMetrics> Session::TrainNow(int updates, const std::function<bool()>& should_stop) {
  if (settings_.frozen)
    return FailedPreconditionError("session " + id_ + " is frozen (inference only)");
  if (updates < 1 || updates > 100000) {
    return InvalidArgumentError("updates: " + std::to_string(updates) + " is outside 1..100000");
  }
  std::lock_guard<std::mutex> lock(trainer_mutex_);
  AR3L_RETURN_IF_ERROR(LoadNewLabels());
  if (trainer_->pair_count() == 0) {
    return FailedPreconditionError("session " + id_ + " has no labels to train on yet");
  }
  const uint64_t before = trainer_->metrics().updates;
  AR3L_RETURN_IF_ERROR(TrainAndPublish(updates, should_stop));
  const std::shared_ptr<const RewardModels> snapshot = models();
  if (snapshot->version() > last_checkpoint_version_) AR3L_RETURN_IF_ERROR(Checkpoint(*snapshot));
  const uint64_t done = trainer_->metrics().updates - before;
  if (done < static_cast<uint64_t>(updates)) {
    return CancelledError("Train stopped after " + std::to_string(done) + " of " +
                          std::to_string(updates) + " updates (model version " +
                          std::to_string(snapshot->version()) + ", checkpointed)");
  }
  return snapshot->metrics();
}

StatusOr<uint64_t> Session::ImportCheckpoint(const std::string& bytes) {
  auto imported = RewardModels::Deserialize(bytes, &settings_.model);
  if (!imported.ok()) return imported.status();
  std::lock_guard<std::mutex> lock(trainer_mutex_);
  auto trainer = PreferenceTrainer::FromModels(**imported);
  if (!trainer.ok()) return trainer.status();
  (*trainer)->SetVersionAtLeast(models()->version());
  trainer_ = std::move(*trainer);
  UseStoredTrainingFrames();
  last_label_id_ = 0;  // the new trainer starts with no pairs: reload every label
  labels_loaded_ = 0;
  AR3L_RETURN_IF_ERROR(LoadNewLabels());
  auto snapshot = trainer_->Snapshot();
  const uint64_t version = snapshot->version();
  AR3L_RETURN_IF_ERROR(Checkpoint(*snapshot));
  AR3L_RETURN_IF_ERROR(Publish(std::move(snapshot)));
  return version;
}

void Session::RequestStop() {
  std::lock_guard<std::mutex> lock(wake_mutex_);
  stop_ = true;
  wake_.notify_all();
}

Status Session::Shutdown() {
  std::call_once(shutdown_once_, [this] {
    {
      std::lock_guard<std::mutex> lock(jobs_mutex_);
      jobs_stop_ = true;  // queued calls are still answered, new ones run inline
    }
    jobs_wake_.notify_all();
    if (inference_.joinable()) inference_.join();
    {
      std::lock_guard<std::mutex> lock(wake_mutex_);
      stop_ = true;
      wake_.notify_all();
    }
    if (worker_.joinable()) worker_.join();
    std::lock_guard<std::mutex> lock(trainer_mutex_);
    // No models when Open's Restore failed (e.g. an unreadable newest checkpoint): nothing to
    // save, and this runs from the destructor of the session Open gives up on.
    const std::shared_ptr<const RewardModels> snapshot = models();
    if (snapshot != nullptr && snapshot->version() > last_checkpoint_version_)
      shutdown_status_ = Checkpoint(*snapshot);
  });
  return shutdown_status_;
}

SessionCounters Session::counters() const {
  SessionCounters c;
  c.frames = c.env_steps = frames_.load();
  c.frame_errors = frame_errors_.load();
  c.labels_duplicate = labels_duplicate_.load();
  c.labels_rejected = labels_rejected_.load();
  c.queries_sampled = queries_sampled_.load();
  c.labels_stored = labels_stored_.load();
  c.labels_loaded = labels_loaded_.load();
  c.train_updates = train_updates_.load();
  c.train_updates_dropped = train_updates_dropped_.load();
  c.relabel_calls = relabel_counters_->calls.load();
  c.relabel_frames = relabel_counters_->frames.load();
  c.relabel_frame_errors = relabel_counters_->frame_errors.load();
  {
    std::lock_guard<std::mutex> lock(const_cast<std::mutex&>(replay_mutex_));
    c.replay_frames = replay_.frame_count();
    c.replay_episodes = replay_.episode_count();
    c.replay_bytes = replay_.bytes();
  }
  std::lock_guard<std::mutex> lock(const_cast<std::mutex&>(env_reward_mutex_));
  c.env_reward_sum = env_reward_sum_;
  c.env_reward_frames = env_reward_frames_;
  return c;
}

}  // namespace ar3l::reward

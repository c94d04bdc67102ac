// One reward session: a goal with its own models, per-env stream state, replay buffer,
// queries and labels. The hot path (ComputeRewards) reads an immutable model snapshot; a
// worker thread samples queries, loads new labels, trains and publishes the next snapshot
// by swapping a pointer, so a reward call never waits for training.
#pragma once

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <future>
#include <memory>
#include <mutex>
#include <optional>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "common/image.h"
#include "common/status.h"
#include "services/reward/compute_pool.h"
#include "services/reward/engine/batch_input.h"
#include "services/reward/engine/engine_limits.h"
#include "services/reward/engine/env_streams.h"
#include "services/reward/engine/pass_scoring.h"
#include "services/reward/engine/relabeler.h"
#include "services/reward/engine/replay_buffer.h"
#include "services/reward/engine/session_settings.h"
#include "services/reward/reward_models.h"
#include "storage/database.h"

namespace ar3l::reward {

class PreferenceTrainer;

using Clock = std::function<int64_t()>;  // Unix epoch milliseconds
int64_t SystemNowMs();

struct SessionCounters {
  uint64_t frames = 0;            // observations rewarded
  uint64_t frame_errors = 0;      // observations rejected
  uint64_t env_steps = 0;         // = frames: each rewarded observation is one env step
  uint64_t queries_sampled = 0;   // pairs written as pending queries
  uint64_t labels_stored = 0;     // labels in storage, counted when stored (Counters.labels)
  uint64_t labels_loaded = 0;     // labels in the trainer's set
  uint64_t labels_duplicate = 0;  // labels for already-labelled queries (nothing changed)
  uint64_t labels_rejected = 0;   // labels refused (bad value, frames, record)
  uint64_t train_updates = 0;
  uint64_t train_updates_dropped = 0;  // scheduled beyond EngineLimits::max_update_backlog
  uint64_t replay_frames = 0, replay_episodes = 0, replay_bytes = 0;
  double env_reward_sum = 0;       // of observations that carried one
  uint64_t env_reward_frames = 0;  // observations that carried one
  uint64_t relabel_calls = 0, relabel_frames = 0, relabel_frame_errors = 0;
};

class Session {
 public:
  ~Session();  // stops the worker and checkpoints
  Session(const Session&) = delete;
  Session& operator=(const Session&) = delete;

  // A session restored from `db` (its newest checkpoint and labels) or new (models seeded
  // from settings.model.seed). The storage row must already exist.
  static StatusOr<std::unique_ptr<Session>> Open(std::string id, SessionSettings settings,
                                                 storage::Database* db, EngineLimits limits,
                                                 Clock clock);

  const std::string& id() const { return id_; }
  const SessionSettings& settings() const { return settings_; }

  // Rewards for a batch (any mix of envs); per-item results in the same order, errors naming
  // the observation's field ("frame: ..."). Calls from many threads are queued to one
  // inference thread that merges what is waiting into one encoder pass (dynamic batching, up
  // to EngineLimits::max_inference_batch observations); requests are applied in arrival
  // order, the observations of one request in their order.
  std::vector<StatusOr<RewardValues>> ComputeRewards(const std::vector<ObservationView>& batch);

  // ComputeRewards in two halves, so that a caller with several requests in flight (a stream)
  // decodes the next one while this one is in inference. Submit decodes on this thread and
  // queues the batch; Collect waits for its rewards and finishes it (replay, counters). Every
  // Submit must be Collected; batches are applied in Submit order. `batch` and the frames it
  // views must stay alive until Collect returns.
  struct Pending {  // one submitted batch; callers only hold it
    PreparedBatch prepared;
    std::promise<void> done;        // set by the inference thread
    std::future<void> done_future;  // taken when queued; invalid when nothing was to infer
  };
  std::unique_ptr<Pending> Submit(const std::vector<ObservationView>& batch);
  std::vector<StatusOr<RewardValues>> Collect(std::unique_ptr<Pending> pending);

  // A relabel call on the newest snapshot (see relabeler.h), which the relabeler keeps for
  // its whole life. FAILED_PRECONDITION when that snapshot's version is below `min_version`.
  StatusOr<std::unique_ptr<Relabeler>> StartRelabel(std::optional<uint64_t> min_version);

  // Runs `updates` gradient steps now on the labels in storage (offline use); publishes and
  // checkpoints. FAILED_PRECONDITION when there are no labels. `should_stop`, when given, is
  // asked between updates: when it says stop, the updates run so far are published and
  // checkpointed all the same, and the result is CANCELLED "Train stopped after N of M updates
  // (model version V, checkpointed)".
  StatusOr<TrainingMetrics> TrainNow(int updates,
                                     const std::function<bool()>& should_stop = nullptr);

  // The current snapshot (never null).
  std::shared_ptr<const RewardModels> models() const { return std::atomic_load(&models_); }
  StatusOr<std::string> ExportCheckpoint() const { return models()->Serialize(); }
  // Validates and installs a checkpoint (INVALID_ARGUMENT on anything else); training
  // continues from it. Returns the new snapshot's version.
  StatusOr<uint64_t> ImportCheckpoint(const std::string& bytes);

  // New labels exist in storage: the worker loads them on its next round.
  void NotifyLabels();
  // Tells the worker to stop after its current round without waiting for it (Shutdown waits),
  // so that a server with many sessions stops them all at once, not one after another.
  void RequestStop();
  // Counts an IngestLabels outcome that added nothing (kDuplicate or kRejected).
  void CountUnusedLabel(bool duplicate);
  // Counts a label just stored for this session (kAccepted): counted when acknowledged, not
  // when the worker loads it for training, which can be seconds later (or never when frozen).
  void CountStoredLabel() { labels_stored_.fetch_add(1); }
  // Counts observations a front end rejected before they reached ComputeRewards.
  void CountFrameErrors(uint64_t count) { frame_errors_.fetch_add(count); }
  // Stops the worker, drains, writes a final checkpoint. Idempotent.
  Status Shutdown();

  SessionCounters counters() const;

 private:
  Session(std::string id, SessionSettings settings, storage::Database* db, EngineLimits limits,
          Clock clock);

  Status Restore();
  // One encoder pass: started (frames converted and packed, members handed to the pool), then
  // finished (rings, comparison heads, results). Infer does both at once.
  struct Pass {
    std::vector<Pending*> jobs;  // answered once the pass is finished
    std::vector<PreparedBatch*> batches;
    size_t frames = 0;
    std::vector<float> pixels;  // [frames, 3, H, W], read by `encoding` until it finishes
    std::shared_ptr<const RewardModels> snapshot;
    std::unique_ptr<EncoderPass> encoding;  // null when it could not start (start_error: why)
    Status start_error;
  };
  std::vector<Pending*> TakeJobs(bool wait);
  std::unique_ptr<Pass> StartPass(std::vector<PreparedBatch*> batches);
  void FinishPass(Pass& pass);
  void Infer(const std::vector<PreparedBatch*>& batches);
  void Finish(PreparedBatch& prepared);
  void InferenceLoop();
  void WorkerLoop();
  Status SampleQueries(uint64_t pairs);
  Status LoadNewLabels();
  // The trainer takes its pairs' frames from the database, through LoadTrainingFrame.
  void UseStoredTrainingFrames();
  // Reads stored frame `frame_id` and prepares it at the model input size as uint8 CHW, as
  // live frames are (trainer thread only).
  Status LoadTrainingFrame(int64_t frame_id, uint8_t* chw);
  // Publishes the updates run, if any: fewer than `updates` when `should_stop` said so.
  Status TrainAndPublish(int updates, const std::function<bool()>& should_stop = nullptr);
  Status Publish(std::unique_ptr<RewardModels> models);
  Status Checkpoint(const RewardModels& models);
  void KeepForReplay(const ObservationView& obs, const cv::Mat* decoded);

  const std::string id_;
  const SessionSettings settings_;
  storage::Database* const db_;
  const EngineLimits limits_;
  const Clock clock_;

  std::shared_ptr<const RewardModels> models_;  // read and swapped with std::atomic_*

  std::mutex streams_mutex_;
  EnvStreams streams_;

  std::mutex replay_mutex_;
  ReplayBuffer replay_;
  std::mt19937_64 replay_rng_;

  std::mutex trainer_mutex_;  // the worker and TrainNow/ImportCheckpoint
  std::unique_ptr<PreferenceTrainer> trainer_;
  std::vector<float> training_frame_floats_;  // LoadTrainingFrame's scratch, under trainer_mutex_
  int64_t last_label_id_ = 0;
  uint64_t last_checkpoint_version_ = 0;
  StepSchedule pair_schedule_, update_schedule_;
  uint64_t steps_seen_by_worker_ = 0;
  std::mt19937_64 sample_rng_;

  std::atomic<uint64_t> frames_{0}, frame_errors_{0}, queries_sampled_{0}, labels_loaded_{0};
  std::atomic<uint64_t> labels_duplicate_{0}, labels_rejected_{0};
  std::atomic<uint64_t> labels_stored_{0};  // from storage at Open, then CountStoredLabel
  std::atomic<uint64_t> train_updates_{0};
  std::atomic<uint64_t> train_updates_dropped_{0};
  const std::shared_ptr<RelabelCounters> relabel_counters_ = std::make_shared<RelabelCounters>();
  std::mutex env_reward_mutex_;
  double env_reward_sum_ = 0;
  uint64_t env_reward_frames_ = 0;
  uint64_t pending_updates_ = 0;  // due by the schedule, not yet run (worker only)

  std::mutex jobs_mutex_;
  std::condition_variable jobs_wake_;
  std::deque<Pending*> jobs_;  // submitted, not yet inferred, in Submit order
  bool jobs_stop_ = false;
  std::thread inference_;  // one thread runs every reward computation: one compute pool

  std::mutex wake_mutex_;
  std::condition_variable wake_;
  bool stop_ = false;
  bool labels_pending_ = true;
  std::thread worker_;
  std::once_flag shutdown_once_;
  Status shutdown_status_;
};

}  // namespace ar3l::reward

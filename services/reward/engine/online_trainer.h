// A session's training side: its PreferenceTrainer, the labels loaded into it, the schedules
// that turn env steps into due queries and updates, and publishing (new snapshots, checkpoints,
// pruning). Its worker thread ("ar3l-train") runs rounds, every 50 ms or when woken:
//   SampleDueQueries  the queries the pair schedule owes (QuerySampler::SampleQueries)
//   LoadNewLabels     labels stored since the last round (ids and values, no frame bytes)
//   RunDueUpdates     the updates the update schedule owes, once labels exist: at most
//                     max_train_updates_per_round now, a backlog of at most
//                     max_update_backlog (the rest dropped), then Publish
// A round holds the trainer's lock; TrainNow and ImportCheckpoint take it too, so they wait
// for a round and the worker waits for them. Reward calls never take it: they read the
// published ModelSnapshot.
//
// The audit set: a label whose id hash (AuditSet::Holds) falls under audit_fraction is never
// trained on; it is kept (its frames at the model input size, the newest kMaxAuditPairs) to
// measure each snapshot. A snapshot is measured when the updates since the last measurement
// reach 4N / (3 * batch_size) for N audit pairs, so that its forward passes over 2N frames stay
// near a quarter of the training compute (an update is a forward and a backward pass, ~3
// forwards, over 2 * batch_size frames); TrainNow always measures. The promotion gate
// (settings.promotion_gate) publishes only measured snapshots, and refuses one whose audit
// accuracy of either model is below the serving snapshot's, measured on the same audit set,
// by more than promotion_margin; with fewer than kGateMinAuditPairs audit pairs it passes
// every snapshot. A refused snapshot is never served; training goes on from its weights.
#pragma once

#include <atomic>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "common/mutex.h"
#include "common/status.h"
#include "services/reward/engine/engine_limits.h"
#include "services/reward/engine/model_snapshot.h"
#include "services/reward/engine/query_sampler.h"
#include "services/reward/engine/replay_buffer.h"
#include "services/reward/engine/session_counters.h"
#include "services/reward/engine/session_settings.h"
#include "services/reward/engine/unix_ms_clock.h"
#include "services/reward/reward_models.h"
#include "storage/database.h"

namespace ar3l::reward {

class PreferenceTrainer;

// Which labels form a session's audit set: a hash of the label's query id (of its own id for an
// inline pair) and the session's seed below `fraction`, so the choice survives restarts.
struct AuditSet {
  static bool Holds(const storage::TrainingLabelRef& label, uint64_t seed, double fraction);
};

// One published snapshot as the inspector's training curves show it.
struct TimelinePoint {
  uint64_t version = 0;
  int64_t unix_ms = 0;
  uint64_t labels_loaded = 0;    // labels in the trainer's set then (audit set excluded)
  int64_t queries_pending = -1;  // the session's pending queries then; -1 when unread
  TrainingMetrics metrics;
};

class OnlineTrainer {
 public:
  // What the trainer works with; all must outlive it.
  struct Wiring {
    std::string session_id;
    const SessionSettings* settings = nullptr;
    storage::Database* db = nullptr;
    EngineLimits limits;
    UnixMsClock clock;
    ModelSnapshot* models = nullptr;      // published here
    QuerySampler* sampler = nullptr;      // asked for the due queries
    std::function<uint64_t()> env_steps;  // rewarded so far, never decreasing
  };
  explicit OnlineTrainer(Wiring wiring);
  ~OnlineTrainer();  // Shutdown

  // Before Start: the newest stored checkpoint (DATA_LOSS when it does not load), or fresh
  // models seeded from the settings; publishes them.
  Status RestoreModels();
  // Loads the labels stored since the last load into the trainer.
  Status LoadNewLabels();
  // Starts the worker thread (not for frozen sessions).
  void Start();

  // Session::TrainNow and Session::ImportCheckpoint (see session.h). Any thread.
  StatusOr<TrainingMetrics> TrainNow(int updates, const std::function<bool()>& should_stop);
  StatusOr<uint64_t> ImportCheckpoint(const std::string& bytes);

  // New labels exist in storage: the next round starts now.
  void NotifyLabels();
  // The worker stops after its current round (between updates); does not wait.
  void RequestStop();
  // Stops and joins the worker, then checkpoints the newest snapshot when it is not yet.
  // Idempotent; repeats the first call's result.
  Status Shutdown();

  // Fills labels_loaded, train_updates, train_updates_dropped, labels_audit, the teacher's
  // ground-truth agreement and the promotion gate's decisions.
  void AddCounters(SessionCounters* counters) const;

  // The published snapshots since the session opened, oldest first, the newest
  // kMaxTimelinePoints. Any thread; never waits for a training round.
  std::vector<TimelinePoint> Timeline() const;
  static constexpr size_t kMaxTimelinePoints = 2000;  // ~200 KB: TrainingMetrics is ~100 B

  static constexpr size_t kMaxAuditPairs = 1024;    // the newest; bounds memory and time
  static constexpr size_t kGateMinAuditPairs = 20;  // fewer: the gate checks nothing

 private:
  // The worker's wake-ups; its own lock, so that waking and stopping never wait for a round.
  class Wake {
   public:
    // Waits up to `period` for new labels or a stop, unless `at_once`; clears the labels
    // flag. False once a stop has been asked for.
    bool WaitForRound(bool at_once);
    void NotifyLabels();
    void RequestStop();
    bool stop_requested() const;

   private:
    mutable Mutex mu_;
    CondVar changed_;
    bool stop_ AR3L_GUARDED_BY(mu_) = false;
    bool labels_pending_ AR3L_GUARDED_BY(mu_) = true;
  };

  void WorkerLoop();
  // One round's phases (the worker thread).
  uint64_t TakeNewSteps() AR3L_REQUIRES(mu_);
  void SampleDueQueries(uint64_t new_steps) AR3L_REQUIRES(mu_);
  void LoadNewLabelsOrWarn() AR3L_REQUIRES(mu_);
  // Returns the backlog left: updates due, not yet run.
  uint64_t RunDueUpdates(uint64_t new_steps, uint64_t backlog) AR3L_REQUIRES(mu_);

  Status LoadNewLabelsLocked() AR3L_REQUIRES(mu_);
  // The trainer takes its pairs' frames from the database, through LoadTrainingFrame.
  void UseStoredTrainingFrames() AR3L_REQUIRES(mu_);
  // Reads stored frame `frame_id` and prepares it at the model input size as uint8 CHW
  // ([3, H, W]), as live frames are.
  Status LoadTrainingFrame(int64_t frame_id, uint8_t* chw) AR3L_REQUIRES(mu_);
  // Publishes the updates run, if any: fewer than `updates` when `should_stop` said so. The
  // snapshot is measured on the audit set when due (always with `audit_now`), and under the
  // promotion gate published only when measured and not worse (see above).
  Status TrainAndPublish(int updates, const std::function<bool()>& should_stop, bool audit_now)
      AR3L_REQUIRES(mu_);
  // One loaded label into the trainer or the audit set, counted.
  Status AddLabel(const storage::TrainingLabelRef& ref) AR3L_REQUIRES(mu_);
  bool AuditDue() const AR3L_REQUIRES(mu_);
  // The audit set's accuracy of `models` (at least one audit pair).
  StatusOr<PairAccuracy> MeasureOnAudit(const RewardModels& models) AR3L_REQUIRES(mu_);
  // The gate's decision on `candidate` (measured): true = publish. Counted and logged.
  StatusOr<bool> PassesGate(const RewardModels& candidate) AR3L_REQUIRES(mu_);
  // Forgets the audit set and the label counts (ImportCheckpoint reloads every label).
  void ResetLoadedLabels() AR3L_REQUIRES(mu_);
  Status Publish(std::unique_ptr<RewardModels> models) AR3L_REQUIRES(mu_);
  Status Checkpoint(const RewardModels& models) AR3L_REQUIRES(mu_);
  void Warn(const std::string& event, const Status& status) const;

  const std::string id_;
  const SessionSettings& settings_;
  storage::Database* const db_;
  const EngineLimits limits_;
  const UnixMsClock clock_;
  ModelSnapshot* const models_;
  QuerySampler* const sampler_;
  const std::function<uint64_t()> env_steps_;

  std::atomic<uint64_t> labels_loaded_{0}, train_updates_{0}, train_updates_dropped_{0};
  std::atomic<uint64_t> labels_overruled_{0};
  mutable Mutex timeline_mu_;  // taken after mu_, never before it
  std::deque<TimelinePoint> timeline_ AR3L_GUARDED_BY(timeline_mu_);
  std::atomic<uint64_t> labels_audit_{0}, labels_with_ground_truth_{0},
      labels_agreeing_ground_truth_{0}, snapshots_promoted_{0}, snapshots_refused_{0};

  // One held-out label: its frames as the trainer would see them ([3, H, W] uint8 each).
  struct AuditPair {
    std::vector<uint8_t> first, second;
    int label = 0;
    int64_t first_frame_id = 0, second_frame_id = 0;  // to apply an overrule
  };
  // The serving snapshot's audit accuracy, valid while the audit set and the version are
  // the ones it was measured at.
  struct ServingAudit {
    uint64_t version = 0;
    uint64_t audit_revision = 0;
    PairAccuracy accuracy;
  };

  Mutex mu_;  // held for a whole round, a TrainNow, an ImportCheckpoint
  std::unique_ptr<PreferenceTrainer> trainer_ AR3L_GUARDED_BY(mu_);
  std::vector<float> training_frame_floats_ AR3L_GUARDED_BY(mu_);  // LoadTrainingFrame's
  int64_t last_label_id_ AR3L_GUARDED_BY(mu_) = 0;
  uint64_t last_checkpoint_version_ AR3L_GUARDED_BY(mu_) = 0;
  StepSchedule pair_schedule_ AR3L_GUARDED_BY(mu_);
  StepSchedule update_schedule_ AR3L_GUARDED_BY(mu_);
  uint64_t steps_seen_ AR3L_GUARDED_BY(mu_) = 0;
  std::deque<AuditPair> audit_ AR3L_GUARDED_BY(mu_);  // oldest first
  uint64_t audit_revision_ AR3L_GUARDED_BY(mu_) = 0;  // + 1 per change of audit_
  uint64_t updates_since_audit_ AR3L_GUARDED_BY(mu_) = 0;
  std::optional<ServingAudit> serving_audit_ AR3L_GUARDED_BY(mu_);

  Wake wake_;
  std::thread worker_;  // Start and Shutdown only
  std::once_flag shutdown_once_;
  Status shutdown_status_;
};

}  // namespace ar3l::reward

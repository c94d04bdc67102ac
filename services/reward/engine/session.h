// One reward session: a goal with its own models, per-env stream state, replay buffer,
// queries and labels. The hot path (ComputeRewards) reads an immutable model snapshot; a
// worker thread samples queries, loads new labels, trains and publishes the next snapshot
// by swapping a pointer, so a reward call never waits for training.
//
// The session wires its parts, each with its own thread or lock:
//   frame_intake.h       checks and decodes a request (the caller's thread)
//   inference_batcher.h  merges queued requests into overlapped passes ("ar3l-infer")
//   live_scorer.h        runs a pass against the env histories (env_streams.h)
//   query_sampler.h      replay admission (the caller's thread) and query sampling
//   online_trainer.h     labels, schedules, training, snapshots, checkpoints ("ar3l-train")
//   session_counters.h   the callers' counters; counters() gathers every part's
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "common/status.h"
#include "services/reward/engine/engine_limits.h"
#include "services/reward/engine/frame_intake.h"
#include "services/reward/engine/inference_batcher.h"
#include "services/reward/engine/live_scorer.h"
#include "services/reward/engine/model_snapshot.h"
#include "services/reward/engine/online_trainer.h"
#include "services/reward/engine/pass_scoring.h"
#include "services/reward/engine/query_sampler.h"
#include "services/reward/engine/relabeler.h"
#include "services/reward/engine/session_counters.h"
#include "services/reward/engine/session_settings.h"
#include "services/reward/engine/unix_ms_clock.h"
#include "services/reward/reward_models.h"
#include "storage/database.h"

namespace ar3l::reward {

class Session {
 public:
  ~Session();  // stops the worker and checkpoints
  Session(const Session&) = delete;
  Session& operator=(const Session&) = delete;

  // A session restored from `db` (its newest checkpoint and labels) or new (models seeded
  // from settings.model.seed). The storage row must already exist.
  static StatusOr<std::unique_ptr<Session>> Open(std::string id, SessionSettings settings,
                                                 storage::Database* db, EngineLimits limits,
                                                 UnixMsClock clock);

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
  // queues the batch; Collect waits for its rewards and records them (replay, counters). Every
  // Submit must be Collected; batches are applied in Submit order. `batch` and the frames it
  // views must stay alive until Collect returns.
  struct Pending : InferenceBatcher::Task {  // one submitted batch; callers only hold it
    DecodedRequest request;
    size_t size() const override { return request.positions.size(); }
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
  std::shared_ptr<const RewardModels> models() const { return models_.Load(); }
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
  void CountStoredLabel() { frame_counters_.CountStoredLabel(); }
  // Counts a label a person gave in the inspector (after CountStoredLabel for a new one).
  void CountHumanLabel() { frame_counters_.CountHumanLabel(); }
  // The published snapshots' metrics over time (see OnlineTrainer::Timeline).
  std::vector<TimelinePoint> Timeline() const { return trainer_.Timeline(); }
  // The recent rewards of each env (the inspector's reward trace).
  const RewardTrace& reward_trace() const { return trace_; }
  // Counts observations a front end rejected before they reached ComputeRewards.
  void CountFrameErrors(uint64_t count) { frame_counters_.CountFrameErrors(count); }
  // Stops the worker, drains, writes a final checkpoint. Idempotent.
  Status Shutdown();

  SessionCounters counters() const;

 private:
  Session(std::string id, SessionSettings settings, storage::Database* db, EngineLimits limits,
          UnixMsClock clock);

  // The batcher's passes: every task it holds is a Pending.
  std::unique_ptr<InferenceBatcher::Pass> StartPass(
      const std::vector<InferenceBatcher::Task*>& tasks);
  // Back on the caller's thread: replay admission of the rewarded frames, counters.
  void RecordOutcomes(const DecodedRequest& request);

  const std::string id_;
  const SessionSettings settings_;
  const EngineLimits limits_;

  ModelSnapshot models_;
  FrameCounters frame_counters_;
  RewardTrace trace_;
  const std::shared_ptr<RelabelCounters> relabel_counters_ = std::make_shared<RelabelCounters>();
  const std::unique_ptr<QuerySampler> sampler_;
  LiveScorer scorer_;
  OnlineTrainer trainer_;
  InferenceBatcher batcher_;  // declared last: stopped (by Shutdown) before the rest go

  std::once_flag shutdown_once_;
  Status shutdown_status_;
};

}  // namespace ar3l::reward

// A session's counters: SessionCounters is what Session::counters() reports; FrameCounters
// holds what the callers' threads count (frames, labels acknowledged by the front end). The
// sampler and the trainer count their own and add them (AddCounters); Session::counters()
// gathers them all.
#pragma once

#include <atomic>
#include <cstdint>

#include "common/mutex.h"

namespace ar3l::reward {

struct SessionCounters {
  uint64_t frames = 0;           // observations rewarded: each is one env step (Counters.env_steps)
  uint64_t frame_errors = 0;     // observations rejected
  uint64_t queries_sampled = 0;  // pairs written as pending queries
  uint64_t labels_stored = 0;    // labels in storage, counted when stored (Counters.labels)
  uint64_t labels_loaded = 0;    // labels in the trainer's set
  uint64_t labels_duplicate = 0;  // labels for already-labelled queries (nothing changed)
  uint64_t labels_rejected = 0;   // labels refused (bad value, frames, record)
  uint64_t train_updates = 0;
  uint64_t train_updates_dropped = 0;  // scheduled beyond EngineLimits::max_update_backlog
  uint64_t replay_frames = 0, replay_episodes = 0, replay_bytes = 0;
  double env_reward_sum = 0;       // of observations that carried one
  uint64_t env_reward_frames = 0;  // observations that carried one
  uint64_t relabel_calls = 0, relabel_frames = 0, relabel_frame_errors = 0;
  uint64_t queries_sampled_active = 0;   // chosen by an active strategy's score
  uint64_t query_candidates_scored = 0;  // candidate pairs the active strategy scored
  double query_scoring_seconds = 0;      // the worker's time spent scoring them
  uint64_t labels_audit = 0;             // loaded labels held out of training
  uint64_t labels_with_ground_truth = 0, labels_agreeing_ground_truth = 0;  // teacher accuracy
  uint64_t snapshots_promoted = 0, snapshots_refused = 0;  // promotion gate decisions
  uint64_t labels_human = 0;      // labels a person gave in the inspector (overrules included)
  uint64_t labels_overruled = 0;  // loaded labels whose value a human overrule replaced
};

// Thread-safe.
class FrameCounters {
 public:
  // One request's outcome: `rewarded` observations (env steps) and `rejected` ones; the env
  // rewards carried by the rewarded ones, `env_reward_frames` of them, summing to
  // `env_reward_sum`.
  void CountRequest(uint64_t rewarded, uint64_t rejected, double env_reward_sum,
                    uint64_t env_reward_frames) {
    if (env_reward_frames != 0) {
      MutexLock lock(&mu_);
      env_reward_sum_ += env_reward_sum;
      env_reward_frames_ += env_reward_frames;
    }
    frames_ += rewarded;
    frame_errors_ += rejected;
  }
  void CountFrameErrors(uint64_t count) { frame_errors_.fetch_add(count); }
  void CountUnusedLabel(bool duplicate) {
    (duplicate ? labels_duplicate_ : labels_rejected_).fetch_add(1);
  }
  void CountStoredLabel() { labels_stored_.fetch_add(1); }
  void CountHumanLabel() { labels_human_.fetch_add(1); }
  void SetStoredLabels(uint64_t count) { labels_stored_ = count; }

  uint64_t frames() const { return frames_.load(); }  // rewarded so far (env steps)

  // Fills frames, frame_errors, labels_stored/duplicate/rejected, env_reward_*.
  void AddCounters(SessionCounters* c) const {
    c->frames = frames_.load();
    c->frame_errors = frame_errors_.load();
    c->labels_duplicate = labels_duplicate_.load();
    c->labels_rejected = labels_rejected_.load();
    c->labels_stored = labels_stored_.load();
    c->labels_human = labels_human_.load();
    MutexLock lock(&mu_);
    c->env_reward_sum = env_reward_sum_;
    c->env_reward_frames = env_reward_frames_;
  }

 private:
  std::atomic<uint64_t> frames_{0}, frame_errors_{0};
  std::atomic<uint64_t> labels_duplicate_{0}, labels_rejected_{0};
  std::atomic<uint64_t> labels_human_{0};
  std::atomic<uint64_t> labels_stored_{0};  // from storage at Open, then CountStoredLabel
  mutable Mutex mu_;                        // the env rewards' sum and count change together
  double env_reward_sum_ AR3L_GUARDED_BY(mu_) = 0;
  uint64_t env_reward_frames_ AR3L_GUARDED_BY(mu_) = 0;
};

}  // namespace ar3l::reward

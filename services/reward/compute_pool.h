// Runs the independent pieces of one model call (one per ensemble member) on several cores at
// once. LibTorch's own intra-op pool stays at one thread (ConfigureComputeThreads(1)): here
// OpenMP's teams sync between every layer, and once a process holds more OpenMP threads than
// cores (one team per calling thread) libgomp stops spinning and every layer pays a futex
// wake-up; one thread per member measured 1.7x the frames/s of a 2-thread team at batch 16.
#pragma once

#include <cstddef>
#include <deque>
#include <exception>
#include <functional>
#include <memory>
#include <thread>
#include <vector>

#include "common/mutex.h"

namespace ar3l::reward {

class ComputePool {
 public:
  // `threads` counts the caller: a pool of 2 starts one helper and the caller does the rest.
  // `background_threads` more run only kBackground jobs, under SCHED_IDLE (nice 19 where the
  // kernel refuses it): they get a core only while no other thread of the machine wants it,
  // so a live pass preempts them at once instead of sharing the cores with them.
  explicit ComputePool(int threads, int background_threads = 0);
  ~ComputePool();
  ComputePool(const ComputePool&) = delete;
  ComputePool& operator=(const ComputePool&) = delete;

  int threads() const { return static_cast<int>(helpers_.size()) + 1; }
  int background_threads() const { return static_cast<int>(background_.size()); }

  // Calls task(0) .. task(count - 1), each once, spread over the caller and the helpers, and
  // returns when all have finished. Safe from many threads at once (their tasks interleave).
  // The first exception a task throws is rethrown here after the others have finished.
  void Run(int count, const std::function<void(int)>& task);

  // Run in three steps, so that the caller can do other work while the helpers run its tasks:
  // Start hands them out and returns at once; Help runs unclaimed ones on the caller until
  // none is left (some may still be running elsewhere); Wait returns when all have finished
  // and rethrows the first exception. Tasks are claimed in index order.
  class Started {
   public:
    ~Started();  // waits for the tasks (an exception is then dropped)
    Started(const Started&) = delete;
    Started& operator=(const Started&) = delete;
    void Help();
    bool HelpOnce();        // runs one unclaimed task; false when none was left
    bool Finished() const;  // every task has returned
    void Wait();

   private:
    friend class ComputePool;
    struct State;
    explicit Started(std::unique_ptr<State> state);
    std::unique_ptr<State> state_;
  };
  // kBackground jobs (a relabel's encoder passes). With background threads, only those run
  // them (the caller's Help and the normal helpers leave them alone); without, the helpers
  // claim them only while no normal job has unclaimed tasks and the caller helps as usual. A
  // live pass never waits for background tasks queued before it.
  enum class Priority { kNormal, kBackground };
  std::unique_ptr<Started> Start(int count, std::function<void(int)> task,
                                 Priority priority = Priority::kNormal);

 private:
  struct Job;
  // Claims and runs `job`'s next task (mutex_ is released while it runs).
  void RunNext(Job* job) AR3L_REQUIRES(mutex_);
  void HelperLoop(bool background);

  // Guards jobs_, stop_ and every Job's claim and completion fields.
  Mutex mutex_;
  CondVar work_;  // helpers: a job has unclaimed tasks, or stop
  CondVar done_;  // callers: a task of theirs finished
  std::deque<Job*> jobs_ AR3L_GUARDED_BY(mutex_);  // jobs with unclaimed tasks, oldest first
  // The job a helper claims from next, or null: a background helper takes the oldest
  // background job; a normal one the oldest normal job, else (without background helpers)
  // the oldest background one.
  Job* NextJob(bool background) const AR3L_REQUIRES(mutex_);
  bool stop_ AR3L_GUARDED_BY(mutex_) = false;
  std::vector<std::thread> helpers_;
  std::vector<std::thread> background_;
};

// Runs `task(0..count-1)` on `pool`, or one after another on this thread when it is null.
inline void RunTasks(ComputePool* pool, int count, const std::function<void(int)>& task) {
  if (pool != nullptr && count > 1) return pool->Run(count, task);
  for (int i = 0; i < count; ++i) task(i);
}

}  // namespace ar3l::reward

// Runs the independent pieces of one model call (one per ensemble member) on several cores at
// once. LibTorch's own intra-op pool stays at one thread (ConfigureComputeThreads(1)): here
// OpenMP's teams sync between every layer, and once a process holds more OpenMP threads than
// cores (one team per calling thread) libgomp stops spinning and every layer pays a futex
// wake-up; one thread per member measured 1.7x the frames/s of a 2-thread team at batch 16.
#pragma once

#include <condition_variable>
#include <cstddef>
#include <deque>
#include <exception>
#include <functional>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

namespace ar3l::reward {

class ComputePool {
 public:
  // `threads` counts the caller: a pool of 2 starts one helper and the caller does the rest.
  explicit ComputePool(int threads);
  ~ComputePool();
  ComputePool(const ComputePool&) = delete;
  ComputePool& operator=(const ComputePool&) = delete;

  int threads() const { return static_cast<int>(helpers_.size()) + 1; }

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
  // kBackground jobs (a relabel's encoder passes) are claimed by the helpers only while no
  // other job has unclaimed tasks, so a live inference pass waits for at most the background
  // tasks already running, not for the ones queued before it.
  enum class Priority { kNormal, kBackground };
  std::unique_ptr<Started> Start(int count, std::function<void(int)> task,
                                 Priority priority = Priority::kNormal);

 private:
  struct Job;
  // Claims and runs `job`'s next task (the lock is released while it runs).
  void RunNext(Job* job, std::unique_lock<std::mutex>& lock);
  void HelperLoop();

  std::mutex mutex_;
  std::condition_variable work_;  // helpers: a job has unclaimed tasks, or stop
  std::condition_variable done_;  // callers: a task of theirs finished
  std::deque<Job*> jobs_;         // jobs with unclaimed tasks, oldest first
  // The job a helper claims from next: the oldest normal one, else the oldest background one.
  Job* NextJob() const;
  bool stop_ = false;
  std::vector<std::thread> helpers_;
};

// Runs `task(0..count-1)` on `pool`, or one after another on this thread when it is null.
inline void RunTasks(ComputePool* pool, int count, const std::function<void(int)>& task) {
  if (pool != nullptr && count > 1) return pool->Run(count, task);
  for (int i = 0; i < count; ++i) task(i);
}

}  // namespace ar3l::reward

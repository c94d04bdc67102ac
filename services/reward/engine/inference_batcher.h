// Dynamic batching for one session (after TF Serving's batching/batch_scheduler.h): callers
// Schedule tasks, each of size() frames; one thread merges whatever is queued, up to
// `max_pass_frames`, into one pass, and runs consecutive passes overlapped by one (see
// Run in inference_batcher.cc). What a pass does is the owner's: the batcher only starts
// passes through `start_pass`, helps with their pool work and completes them.
//
// A caller may rely on:
//  * passes complete in Schedule order, one at a time, so state a pass advances (env rings)
//    sees the tasks in that order; a task is in exactly one pass;
//  * a task's pass has completed, and everything it wrote is visible, when WaitUntilCompleted
//    returns;
//  * after Stop, every queued task is still completed by the batcher's thread, and Schedule
//    runs a new task's pass inline on the caller's thread (those passes are not ordered
//    against each other or against the queued ones).
#pragma once

#include <cstddef>
#include <deque>
#include <functional>
#include <future>
#include <memory>
#include <thread>
#include <vector>

#include "common/mutex.h"

namespace ar3l::reward {

class InferenceBatcher {
 public:
  // One caller's unit of work. The batcher never owns a task; it must stay alive until
  // WaitUntilCompleted returns.
  class Task {
   public:
    virtual ~Task() = default;
    virtual size_t size() const = 0;  // frames it adds to a pass, > 0
    // Returns once the task's pass has completed (at once when it was never scheduled).
    void WaitUntilCompleted() {
      if (completed_future_.valid()) completed_future_.wait();
    }

   private:
    friend class InferenceBatcher;
    std::promise<void> completed_;
    std::future<void> completed_future_;  // valid once scheduled
  };

  // One pass over some tasks, begun by `start_pass` (which may already have handed its work
  // to a compute pool). Driven by one thread at a time.
  class Pass {
   public:
    virtual ~Pass() = default;
    // Runs one piece of the pass's pool work that nobody has claimed yet, on this thread;
    // false when none was left.
    virtual bool HelpOnce() = 0;
    // All of the pass's pool work has finished (on any thread), so Complete will not wait.
    virtual bool PoolWorkDone() const = 0;
    // Waits for the pool work and writes every task's results.
    virtual void Complete() = 0;
  };
  using StartPass = std::function<std::unique_ptr<Pass>(const std::vector<Task*>& tasks)>;

  InferenceBatcher(size_t max_pass_frames, StartPass start_pass);
  ~InferenceBatcher();  // Stop
  InferenceBatcher(const InferenceBatcher&) = delete;
  InferenceBatcher& operator=(const InferenceBatcher&) = delete;

  // Starts the batcher's thread, named `thread_name`. Call once, before the first Schedule
  // that should be batched.
  void Start(const char* thread_name);
  // Queues `task` and returns at once; before Start or after Stop, runs its pass here and
  // returns when it has completed. Any thread.
  void Schedule(Task* task);
  // Completes the queued tasks, ends the thread and waits for it. Idempotent, but not for two
  // threads at once (the session calls it under its shutdown once_flag).
  void Stop();

 private:
  std::vector<Task*> TakeTasks(bool wait) AR3L_EXCLUDES(mu_);
  void Run();  // the batcher's thread
  void CompletePass(Pass& pass, const std::vector<Task*>& tasks);

  const size_t max_pass_frames_;
  const StartPass start_pass_;

  Mutex mu_;
  CondVar queued_;                                // a task was queued, or stopping
  std::deque<Task*> queue_ AR3L_GUARDED_BY(mu_);  // scheduled, not yet in a pass, in order
  bool running_ AR3L_GUARDED_BY(mu_) = false;     // Start was called, Stop not yet
  std::thread thread_;                            // Start and Stop only
};

}  // namespace ar3l::reward

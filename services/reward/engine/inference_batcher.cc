#include "services/reward/engine/inference_batcher.h"

#include <utility>

#include "common/thread_name.h"

namespace ar3l::reward {

InferenceBatcher::InferenceBatcher(size_t max_pass_frames, StartPass start_pass)
    : max_pass_frames_(max_pass_frames), start_pass_(std::move(start_pass)) {}

InferenceBatcher::~InferenceBatcher() { Stop(); }

void InferenceBatcher::Start(const char* thread_name) {
  {
    MutexLock lock(&mu_);
    running_ = true;
  }
  thread_ = std::thread([this] { Run(); });
  NameThread(thread_, thread_name);
}

void InferenceBatcher::Schedule(Task* task) {
  task->completed_future_ = task->completed_.get_future();
  {
    MutexLock lock(&mu_);
    if (running_) {
      queue_.push_back(task);
      queued_.Signal();
      return;
    }
  }
  // Stopped (or not started): no batcher thread to hand the task to.
  std::unique_ptr<Pass> pass = start_pass_({task});
  while (pass->HelpOnce()) {
  }
  CompletePass(*pass, {task});
}

void InferenceBatcher::Stop() {
  {
    MutexLock lock(&mu_);
    running_ = false;  // queued tasks are still completed, new ones run inline
  }
  queued_.SignalAll();
  if (thread_.joinable()) thread_.join();
}

std::vector<InferenceBatcher::Task*> InferenceBatcher::TakeTasks(bool wait) {
  std::vector<Task*> tasks;
  MutexLock lock(&mu_);
  if (wait) {
    while (running_ && queue_.empty()) queued_.Wait(&mu_);
  }
  // Everything queued, up to the frame cap: concurrent callers share one pass.
  size_t frames = 0;
  while (!queue_.empty() &&
         (tasks.empty() || frames + queue_.front()->size() <= max_pass_frames_)) {
    frames += queue_.front()->size();
    tasks.push_back(queue_.front());
    queue_.pop_front();
  }
  return tasks;
}

void InferenceBatcher::CompletePass(Pass& pass, const std::vector<Task*>& tasks) {
  pass.Complete();
  for (Task* task : tasks) task->completed_.set_value();
}

void InferenceBatcher::Run() {
  // Passes overlap by one. Once this thread has run its share of a pass's pool work, it takes
  // what is queued and starts the next pass (packing it, handing its work to the pool); it
  // works on that until the helpers have finished the first pass's last pieces, then completes
  // the first pass (for the session: rings, comparison heads, answers) while the helpers go on
  // with the second. Passes complete in order, so ring updates stay in Schedule order. With 4
  // synchronous streams x 16 envs this gave ~7% more frames/s (docs/benchmarks.md).
  std::unique_ptr<Pass> current;
  std::vector<Task*> current_tasks;
  for (;;) {
    std::vector<Task*> tasks = TakeTasks(/*wait=*/current == nullptr);
    if (tasks.empty() && current == nullptr) return;  // stopping, and nothing left to answer
    std::unique_ptr<Pass> next;
    if (!tasks.empty()) next = start_pass_(tasks);
    if (current != nullptr) {
      if (next != nullptr) {
        while (!current->PoolWorkDone() && next->HelpOnce()) {
        }
      }
      CompletePass(*current, current_tasks);
    }
    if (next != nullptr) {
      while (next->HelpOnce()) {
      }
    }
    current = std::move(next);
    current_tasks = std::move(tasks);
  }
}

}  // namespace ar3l::reward

#include "services/reward/compute_pool.h"

#include <algorithm>

#include "services/common/thread_name.h"

namespace ar3l::reward {

struct ComputePool::Job {
  const std::function<void(int)>* task;
  int count;
  int next = 0;      // first unclaimed task
  int finished = 0;  // tasks that have returned
  std::exception_ptr error;
};

ComputePool::ComputePool(int threads) {
  for (int i = 1; i < std::max(1, threads); ++i) {
    NameThread(helpers_.emplace_back([this] { HelperLoop(); }), "ar3l-compute");
  }
}

ComputePool::~ComputePool() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  work_.notify_all();
  for (std::thread& helper : helpers_) helper.join();
}

void ComputePool::RunNext(Job* job, std::unique_lock<std::mutex>& lock) {
  const int index = job->next++;
  if (job->next == job->count) {  // fully claimed: no one else may take from it
    jobs_.erase(std::find(jobs_.begin(), jobs_.end(), job));
  }
  lock.unlock();
  std::exception_ptr error;
  try {
    (*job->task)(index);
  } catch (...) {
    error = std::current_exception();
  }
  lock.lock();
  if (error && !job->error) job->error = error;
  if (++job->finished == job->count) done_.notify_all();
}

void ComputePool::Run(int count, const std::function<void(int)>& task) {
  if (count <= 0) return;
  Job job{&task, count, 0, 0, nullptr};
  std::unique_lock<std::mutex> lock(mutex_);
  jobs_.push_back(&job);
  if (count > 1) work_.notify_all();
  // The caller works on its own job only, so a latency-bound call (inference) never runs a
  // long task of someone else's (a training step) before its own.
  while (job.next < job.count) RunNext(&job, lock);
  done_.wait(lock, [&] { return job.finished == job.count; });
  lock.unlock();
  if (job.error) std::rethrow_exception(job.error);
}

void ComputePool::HelperLoop() {
  std::unique_lock<std::mutex> lock(mutex_);
  for (;;) {
    work_.wait(lock, [&] { return stop_ || !jobs_.empty(); });
    if (jobs_.empty()) return;  // stop, and nothing left to claim
    RunNext(jobs_.front(), lock);
  }
}

}  // namespace ar3l::reward

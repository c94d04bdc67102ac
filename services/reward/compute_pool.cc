#include "services/reward/compute_pool.h"

#include <pthread.h>
#include <sched.h>
#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>

#include "common/thread_name.h"

namespace ar3l::reward {

// next, finished and error are the pool's mutex_'s (a Job cannot name it for the analysis).
struct ComputePool::Job {
  const std::function<void(int)>* task;
  int count;
  int next = 0;      // first unclaimed task
  int finished = 0;  // tasks that have returned
  std::exception_ptr error;
  bool background = false;
};

namespace {

// Lowest CPU priority for the calling thread. Raising one's own nice value (or moving to
// SCHED_IDLE) needs no privilege; going back would, so only threads that stay in the
// background call it.
void LowerOwnPriority() {
  sched_param param{};
  if (pthread_setschedparam(pthread_self(), SCHED_IDLE, &param) != 0) {
    setpriority(PRIO_PROCESS, static_cast<id_t>(syscall(SYS_gettid)), 19);
  }
}

}  // namespace

ComputePool::ComputePool(int threads, int background_threads) {
  for (int i = 1; i < std::max(1, threads); ++i) {
    NameThread(helpers_.emplace_back([this] { HelperLoop(false); }), "ar3l-compute");
  }
  for (int i = 0; i < background_threads; ++i) {
    NameThread(background_.emplace_back([this] {
      LowerOwnPriority();
      HelperLoop(true);
    }),
               "ar3l-compute-bg");
  }
}

ComputePool::~ComputePool() {
  {
    MutexLock lock(&mutex_);
    stop_ = true;
  }
  work_.SignalAll();
  for (std::thread& helper : helpers_) helper.join();
  for (std::thread& helper : background_) helper.join();
}

void ComputePool::RunNext(Job* job) {
  const int index = job->next++;
  if (job->next == job->count) {  // fully claimed: no one else may take from it
    jobs_.erase(std::find(jobs_.begin(), jobs_.end(), job));
  }
  mutex_.Unlock();
  std::exception_ptr error;
  try {
    (*job->task)(index);
  } catch (...) {
    error = std::current_exception();
  }
  mutex_.Lock();
  if (error && !job->error) job->error = error;
  if (++job->finished == job->count) done_.SignalAll();
}

void ComputePool::Run(int count, const std::function<void(int)>& task) {
  // The caller works on its own job only (Wait helps with it alone), so a latency-bound call
  // (inference) never runs a long task of someone else's (a training step) before its own.
  if (count > 0) Start(count, task)->Wait();
}

struct ComputePool::Started::State {
  ComputePool* pool;
  std::function<void(int)> task;  // the job points here
  Job job;
  bool waited = false;
};

ComputePool::Started::Started(std::unique_ptr<State> state) : state_(std::move(state)) {}

ComputePool::Started::~Started() {
  if (state_->waited) return;
  try {
    Wait();
  } catch (...) {  // the owner did not wait: nobody is left to hear of it
  }
}

void ComputePool::Started::Help() {
  while (HelpOnce()) {
  }
}

bool ComputePool::Started::HelpOnce() {
  ComputePool& pool = *state_->pool;
  // A background job with background threads stays on them: the caller runs at normal
  // priority.
  if (state_->job.background && !pool.background_.empty()) return false;
  MutexLock lock(&pool.mutex_);
  if (state_->job.next == state_->job.count) return false;
  pool.RunNext(&state_->job);
  return true;
}

bool ComputePool::Started::Finished() const {
  MutexLock lock(&state_->pool->mutex_);
  return state_->job.finished == state_->job.count;
}

void ComputePool::Started::Wait() {
  Help();  // what no helper has claimed yet would otherwise wait for one
  ComputePool& pool = *state_->pool;
  std::exception_ptr error;
  {
    MutexLock lock(&pool.mutex_);
    pool.done_.Wait(&pool.mutex_, [&] { return state_->job.finished == state_->job.count; });
    state_->waited = true;
    error = state_->job.error;
  }
  if (error) std::rethrow_exception(error);
}

std::unique_ptr<ComputePool::Started> ComputePool::Start(int count, std::function<void(int)> task,
                                                         Priority priority) {
  auto state = std::make_unique<Started::State>();
  state->pool = this;
  state->task = std::move(task);
  state->job =
      Job{&state->task, std::max(0, count), 0, 0, nullptr, priority == Priority::kBackground};
  if (state->job.count > 0) {
    MutexLock lock(&mutex_);
    jobs_.push_back(&state->job);
    work_.SignalAll();
  }
  return std::unique_ptr<Started>(new Started(std::move(state)));
}

void ComputePool::HelperLoop(bool background) {
  MutexLock lock(&mutex_);
  for (;;) {
    Job* job = nullptr;
    work_.Wait(&mutex_, [&]() AR3L_REQUIRES(mutex_) {
      return (job = NextJob(background)) != nullptr || stop_;
    });
    if (job == nullptr) return;  // stop, and nothing left to claim
    RunNext(job);
  }
}

ComputePool::Job* ComputePool::NextJob(bool background) const {
  const bool split = !background_.empty();
  for (Job* job : jobs_) {
    if (job->background == background) return job;
  }
  if (!background && !split && !jobs_.empty()) return jobs_.front();
  return nullptr;
}

}  // namespace ar3l::reward

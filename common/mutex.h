// A mutex, its scoped lock and a condition variable that clang's thread-safety analysis
// understands (leveldb's port::Mutex / MutexLock / CondVar, over the standard library).
// Fields a Mutex guards are declared AR3L_GUARDED_BY(mu_) (common/thread_annotations.h).
#pragma once

#include <chrono>
#include <condition_variable>
#include <mutex>
#include <utility>

#include "common/thread_annotations.h"

namespace ar3l {

class AR3L_CAPABILITY("mutex") Mutex {
 public:
  Mutex() = default;
  Mutex(const Mutex&) = delete;
  Mutex& operator=(const Mutex&) = delete;

  void Lock() AR3L_ACQUIRE() { mu_.lock(); }
  void Unlock() AR3L_RELEASE() { mu_.unlock(); }
  // Tells the analysis that the caller holds the mutex (where it cannot see it).
  void AssertHeld() const AR3L_ASSERT_CAPABILITY(this) {}

 private:
  friend class CondVar;
  std::mutex mu_;
};

// Holds `mu` for its scope.
class AR3L_SCOPED_CAPABILITY MutexLock {
 public:
  explicit MutexLock(Mutex* mu) AR3L_ACQUIRE(mu) : mu_(mu) { mu_->Lock(); }
  ~MutexLock() AR3L_RELEASE() { mu_->Unlock(); }
  MutexLock(const MutexLock&) = delete;
  MutexLock& operator=(const MutexLock&) = delete;

 private:
  Mutex* const mu_;
};

// A condition variable; each wait takes the Mutex it waits under, held by the caller, and
// returns with it held again (absl::CondVar's contract). Predicates run with it held.
class CondVar {
 public:
  CondVar() = default;
  CondVar(const CondVar&) = delete;
  CondVar& operator=(const CondVar&) = delete;

  void Wait(Mutex* mu) AR3L_REQUIRES(mu) {
    std::unique_lock<std::mutex> lock(mu->mu_, std::adopt_lock);
    cv_.wait(lock);
    lock.release();
  }
  // Waits until `done()` is true. (`done` is called from the standard library's wait, so a
  // lambda annotated AR3L_REQUIRES(mu) passes the analysis, as with WaitFor.)
  template <typename Predicate>
  void Wait(Mutex* mu, Predicate done) AR3L_REQUIRES(mu) {
    std::unique_lock<std::mutex> lock(mu->mu_, std::adopt_lock);
    cv_.wait(lock, done);
    lock.release();
  }
  // Waits until `done()` or `timeout` has passed (on the steady clock, as
  // std::condition_variable::wait_for); returns done().
  template <typename Rep, typename Period, typename Predicate>
  bool WaitFor(Mutex* mu, std::chrono::duration<Rep, Period> timeout, Predicate done)
      AR3L_REQUIRES(mu) {
    return WaitUntil(mu, std::chrono::steady_clock::now() + timeout, std::move(done));
  }
  // Waits until `done()` or `deadline`; returns done().
  template <typename ClockType, typename Duration, typename Predicate>
  bool WaitUntil(Mutex* mu, std::chrono::time_point<ClockType, Duration> deadline, Predicate done)
      AR3L_REQUIRES(mu) {
    std::unique_lock<std::mutex> lock(mu->mu_, std::adopt_lock);
    const bool result = cv_.wait_until(lock, deadline, done);
    lock.release();
    return result;
  }
  void Signal() { cv_.notify_one(); }
  void SignalAll() { cv_.notify_all(); }

 private:
  std::condition_variable cv_;
};

}  // namespace ar3l

#include "services/reward/server/call_tracker.h"

#include <grpc/grpc.h>

#include <algorithm>
#include <thread>

namespace ar3l::reward::server {
namespace {

using SteadyClock = std::chrono::steady_clock;

}  // namespace

CallTracker::WorkScope::WorkScope(CallTracker* tracker) : tracker_(tracker) {
  MutexLock lock(&tracker_->work_mutex_);
  ++tracker_->work_in_progress_;
}

CallTracker::WorkScope::~WorkScope() {
  MutexLock lock(&tracker_->work_mutex_);
  if (--tracker_->work_in_progress_ == 0) tracker_->work_done_.SignalAll();
}

CallTracker::CallScope::CallScope(CallTracker* tracker, grpc::ServerContext* context, bool stream,
                                  bool stops_early)
    : tracker_(tracker) {
  MutexLock lock(&tracker_->calls_mutex_);
  open_ = tracker_->open_calls_.insert(tracker_->open_calls_.end(),
                                       OpenCall{context, stream, stops_early});
}

CallTracker::CallScope::~CallScope() {
  MutexLock lock(&tracker_->calls_mutex_);
  tracker_->open_calls_.erase(open_);
}

bool CallTracker::CallScope::ended() const {
  MutexLock lock(&tracker_->calls_mutex_);
  return open_->ended;
}

Status CallTracker::Refuse() {
  last_refusal_.store(SteadyClock::now().time_since_epoch().count());
  return UnavailableError(kShuttingDown);
}

void CallTracker::BeginDrain() {
  last_refusal_.store(SteadyClock::now().time_since_epoch().count());  // calls may be on the way
  draining_.store(true);
}

void CallTracker::StopWork() { work_stopped_.store(true); }

bool CallTracker::WaitForStoppingCalls(std::chrono::system_clock::time_point deadline) {
  for (;;) {
    {
      MutexLock lock(&calls_mutex_);
      if (std::none_of(open_calls_.begin(), open_calls_.end(),
                       [](const OpenCall& call) { return call.stops_early; })) {
        return true;
      }
    }
    if (std::chrono::system_clock::now() >= deadline) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
}

bool CallTracker::WaitUntilIdle(std::chrono::system_clock::time_point deadline) {
  MutexLock lock(&work_mutex_);
  return work_done_.WaitUntil(&work_mutex_, deadline,
                              [&]() AR3L_REQUIRES(work_mutex_) { return work_in_progress_ == 0; });
}

void CallTracker::EndOpenCalls(bool grace_expired) {
  MutexLock lock(&calls_mutex_);
  for (OpenCall& call : open_calls_) {
    if (call.ended || !(call.stream || grace_expired)) continue;
    if (call.stops_early && work_stopped_.load()) continue;  // it answers for itself
    call.ended = true;
    // The transport sends this status at once; a Read the handler is blocked in returns false
    // and the handler ends as at a half-close (its own status is then dropped). A registered
    // call's context is alive: CallScope unregisters it under this lock before it returns.
    grpc_call_cancel_with_status(call.context->c_call(), GRPC_STATUS_UNAVAILABLE, kShuttingDown,
                                 nullptr);
  }
}

void CallTracker::WaitUntilQuiet(std::chrono::milliseconds quiet,
                                 std::chrono::system_clock::time_point deadline) {
  for (;;) {
    const SteadyClock::duration since =
        SteadyClock::now().time_since_epoch() - SteadyClock::duration(last_refusal_.load());
    const auto left = deadline - std::chrono::system_clock::now();
    if (since >= quiet || left <= left.zero()) return;
    std::this_thread::sleep_for(std::min<SteadyClock::duration>(
        quiet - since, std::chrono::duration_cast<SteadyClock::duration>(left)));
  }
}

}  // namespace ar3l::reward::server

// The reward service's calls for graceful shutdown: which are open (to end them UNAVAILABLE
// with the service's message), how much work is in progress (to wait for it), and whether
// new work is refused. Knows nothing of what the calls do.
#pragma once

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <chrono>
#include <cstdint>
#include <list>

#include "common/mutex.h"
#include "common/status.h"

namespace ar3l::reward::server {

// What a call refused or ended by shutdown is answered, with UNAVAILABLE.
inline constexpr char kShuttingDown[] = "server is shutting down";

class CallTracker {
 private:
  // A call whose handler is running, for EndOpenCalls.
  struct OpenCall {
    grpc::ServerContext* context;
    bool stream;
    bool stops_early;    // Train: after StopWork it answers itself, between two updates
    bool ended = false;  // by EndOpenCalls
  };

 public:
  CallTracker() = default;
  CallTracker(const CallTracker&) = delete;
  CallTracker& operator=(const CallTracker&) = delete;

  // Counts one unit of work (a unary call, a stream message) for WaitUntilIdle.
  class WorkScope {
   public:
    explicit WorkScope(CallTracker* tracker);
    ~WorkScope();
    WorkScope(const WorkScope&) = delete;
    WorkScope& operator=(const WorkScope&) = delete;

   private:
    CallTracker* const tracker_;
  };

  // Registers one call as open while its handler runs.
  class CallScope {
   public:
    // `stops_early`: a call (Train) that after StopWork answers for itself.
    CallScope(CallTracker* tracker, grpc::ServerContext* context, bool stream, bool stops_early);
    ~CallScope();
    CallScope(const CallScope&) = delete;
    CallScope& operator=(const CallScope&) = delete;
    // Whether EndOpenCalls has ended the call (its status is then already sent).
    bool ended() const;

   private:
    CallTracker* const tracker_;
    std::list<OpenCall>::iterator open_;
  };

  bool draining() const { return draining_.load(); }
  // Whether StopWork has been called: work that can stop early stops now.
  bool work_stopped() const { return work_stopped_.load(); }
  // UNAVAILABLE "server is shutting down", noted for WaitUntilQuiet.
  Status Refuse();

  // See RewardServiceImpl: the steps of a graceful shutdown, in this order.
  void BeginDrain();
  bool WaitUntilIdle(std::chrono::system_clock::time_point deadline);
  void StopWork();
  bool WaitForStoppingCalls(std::chrono::system_clock::time_point deadline);
  void EndOpenCalls(bool grace_expired);
  void WaitUntilQuiet(std::chrono::milliseconds quiet,
                      std::chrono::system_clock::time_point deadline);

 private:
  std::atomic<bool> draining_{false};
  std::atomic<int64_t> last_refusal_{0};  // steady_clock ticks, for WaitUntilQuiet
  std::atomic<bool> work_stopped_{false};

  mutable Mutex calls_mutex_;
  std::list<OpenCall> open_calls_ AR3L_GUARDED_BY(calls_mutex_);

  Mutex work_mutex_;
  CondVar work_done_;
  int64_t work_in_progress_ AR3L_GUARDED_BY(work_mutex_) = 0;
};

}  // namespace ar3l::reward::server

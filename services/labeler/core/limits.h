// What keeps the labeler polite and within its means: a per-backend rate limiter (requests and
// tokens per minute), the retry policy of ../shared/reference/vlm-http-apis.md, and budget caps.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <optional>
#include <random>
#include <string>

#include "common/mutex.h"
#include "common/status.h"

namespace ar3l::labeler {

using Clock = std::chrono::steady_clock;

// Two token buckets, each holding at most one minute's allowance and refilled continuously.
// A request waits until both buckets can pay for it; a server's retry hint (429) pauses every
// request of the backend until then, not only the one that got it.
class RateLimiter {
 public:
  // 0 = unlimited.
  RateLimiter(double requests_per_minute, double tokens_per_minute);

  // Waits for one request costing `estimated_tokens`. false when `cancel` became true first.
  bool Acquire(uint32_t estimated_tokens, const std::atomic<bool>* cancel);
  // Charges the difference once the real token count is known (may go into debt).
  void Settle(uint32_t estimated_tokens, uint32_t actual_tokens);
  // No request starts before `until`.
  void HoldUntil(Clock::time_point until);
  // Wakes every waiter (to notice cancellation).
  void WakeAll();

 private:
  void RefillLocked(Clock::time_point now) AR3L_REQUIRES(mutex_);

  const double requests_per_minute_;
  const double tokens_per_minute_;
  Mutex mutex_;
  CondVar changed_;
  double requests_ AR3L_GUARDED_BY(mutex_) = 0;
  double tokens_ AR3L_GUARDED_BY(mutex_) = 0;
  Clock::time_point last_refill_ AR3L_GUARDED_BY(mutex_);
  Clock::time_point hold_until_ AR3L_GUARDED_BY(mutex_);
  uint64_t wakeups_ AR3L_GUARDED_BY(mutex_) = 0;  // HoldUntil and WakeAll calls: waiters look again
};

// Which failures are retried, and how long to wait before the next attempt.
struct RetryPolicy {
  int max_attempts = 6;  // attempts per HTTP call, the first one included
  std::chrono::milliseconds initial_backoff{500};
  std::chrono::milliseconds max_backoff{8'000};
  // A server hint longer than this is not waited for: the call fails (and the query goes back).
  std::chrono::milliseconds max_server_hint{60'000};

  // The wait before attempt `attempt + 1` (attempt counts from 1): the server's hint when it
  // gave one, else capped exponential backoff with full jitter (uniform in [0, cap]).
  std::chrono::milliseconds Backoff(int attempt, std::optional<std::chrono::milliseconds> hint,
                                    std::mt19937_64& rng) const;
};

// Caps on what one labeler run may spend. Thread-safe.
class Budget {
 public:
  Budget(uint64_t max_queries, uint64_t max_tokens);  // 0 = no cap

  // Reserves one VLM query; false (with reason()) once a cap is reached.
  bool TryStartQuery();
  void AddTokens(uint64_t tokens);

  bool exhausted() const { return exhausted_.load(); }
  std::string reason() const;
  uint64_t queries() const { return queries_.load(); }
  uint64_t tokens() const { return tokens_.load(); }
  uint64_t max_queries() const { return max_queries_; }
  uint64_t max_tokens() const { return max_tokens_; }

 private:
  void Exhaust(const std::string& reason);

  const uint64_t max_queries_;
  const uint64_t max_tokens_;
  std::atomic<uint64_t> queries_{0};
  std::atomic<uint64_t> tokens_{0};
  std::atomic<bool> exhausted_{false};
  mutable Mutex mutex_;
  std::string reason_ AR3L_GUARDED_BY(mutex_);
};

}  // namespace ar3l::labeler

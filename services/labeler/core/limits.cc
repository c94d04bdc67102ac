#include "services/labeler/core/limits.h"

#include <algorithm>
#include <ctime>

namespace ar3l::labeler {

RateLimiter::RateLimiter(double requests_per_minute, double tokens_per_minute)
    : requests_per_minute_(requests_per_minute),
      tokens_per_minute_(tokens_per_minute),
      requests_(requests_per_minute),
      tokens_(tokens_per_minute),
      last_refill_(Clock::now()) {}

void RateLimiter::RefillLocked(Clock::time_point now) {
  const double minutes = std::chrono::duration<double>(now - last_refill_).count() / 60.0;
  last_refill_ = now;
  if (requests_per_minute_ > 0) {
    requests_ = std::min(requests_per_minute_, requests_ + minutes * requests_per_minute_);
  }
  if (tokens_per_minute_ > 0) {
    tokens_ = std::min(tokens_per_minute_, tokens_ + minutes * tokens_per_minute_);
  }
}

bool RateLimiter::Acquire(uint32_t estimated_tokens, const std::atomic<bool>* cancel) {
  MutexLock lock(&mutex_);
  // A request bigger than a whole minute's allowance waits for a full bucket, not forever.
  const double token_cost =
      tokens_per_minute_ > 0 ? std::min<double>(estimated_tokens, tokens_per_minute_) : 0;
  while (true) {
    if (cancel != nullptr && cancel->load()) return false;
    const Clock::time_point now = Clock::now();
    RefillLocked(now);
    Clock::time_point wake = now;
    if (hold_until_ > now) wake = hold_until_;
    if (requests_per_minute_ > 0 && requests_ < 1) {
      const double wait_s = (1 - requests_) / requests_per_minute_ * 60.0;
      wake = std::max(wake, now + std::chrono::duration_cast<Clock::duration>(
                                      std::chrono::duration<double>(wait_s)));
    }
    if (tokens_per_minute_ > 0 && tokens_ < token_cost) {
      const double wait_s = (token_cost - tokens_) / tokens_per_minute_ * 60.0;
      wake = std::max(wake, now + std::chrono::duration_cast<Clock::duration>(
                                      std::chrono::duration<double>(wait_s)));
    }
    if (wake == now) {
      if (requests_per_minute_ > 0) requests_ -= 1;
      if (tokens_per_minute_ > 0) tokens_ -= token_cost;
      return true;
    }
    // Wake at least every 200 ms to notice cancellation even without WakeAll.
    const uint64_t wakeups = wakeups_;
    changed_.WaitUntil(&mutex_, std::min(wake, now + std::chrono::milliseconds(200)), [&] {
      mutex_.AssertHeld();
      return wakeups_ != wakeups;
    });
  }
}

void RateLimiter::Settle(uint32_t estimated_tokens, uint32_t actual_tokens) {
  if (tokens_per_minute_ <= 0) return;
  MutexLock lock(&mutex_);
  tokens_ -= static_cast<double>(actual_tokens) - static_cast<double>(estimated_tokens);
  tokens_ = std::min(tokens_, tokens_per_minute_);
}

void RateLimiter::HoldUntil(Clock::time_point until) {
  {
    MutexLock lock(&mutex_);
    hold_until_ = std::max(hold_until_, until);
    ++wakeups_;
  }
  changed_.SignalAll();
}

void RateLimiter::WakeAll() {
  {
    MutexLock lock(&mutex_);
    ++wakeups_;
  }
  changed_.SignalAll();
}

std::chrono::milliseconds RetryPolicy::Backoff(int attempt,
                                               std::optional<std::chrono::milliseconds> hint,
                                               std::mt19937_64& rng) const {
  if (hint) return *hint;
  const int doublings = std::clamp(attempt - 1, 0, 30);
  const int64_t cap = std::min<int64_t>(
      max_backoff.count(), initial_backoff.count() * (int64_t(1) << std::min(doublings, 20)));
  std::uniform_int_distribution<int64_t> jitter(0, std::max<int64_t>(cap, 0));
  return std::chrono::milliseconds(jitter(rng));
}

Budget::Budget(uint64_t max_queries, uint64_t max_tokens)
    : max_queries_(max_queries), max_tokens_(max_tokens) {}

bool Budget::TryStartQuery() {
  if (exhausted_.load()) return false;
  if (max_tokens_ > 0 && tokens_.load() >= max_tokens_) {
    Exhaust("token budget reached (" + std::to_string(tokens_.load()) + " of " +
            std::to_string(max_tokens_) + " tokens)");
    return false;
  }
  if (max_queries_ == 0) {
    queries_.fetch_add(1);
    return true;
  }
  uint64_t current = queries_.load();
  while (current < max_queries_) {
    if (queries_.compare_exchange_weak(current, current + 1)) return true;
  }
  Exhaust("query budget reached (" + std::to_string(max_queries_) + " VLM queries)");
  return false;
}

void Budget::AddTokens(uint64_t tokens) {
  const uint64_t total = tokens_.fetch_add(tokens) + tokens;
  if (max_tokens_ > 0 && total >= max_tokens_) {
    Exhaust("token budget reached (" + std::to_string(total) + " of " +
            std::to_string(max_tokens_) + " tokens)");
  }
}

void Budget::Exhaust(const std::string& reason) {
  MutexLock lock(&mutex_);
  if (exhausted_.load()) return;
  char when[32];
  const std::time_t now = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&now, &tm);
  std::strftime(when, sizeof(when), "%Y-%m-%dT%H:%M:%SZ", &tm);
  reason_ = reason + " at " + when;
  exhausted_.store(true);
}

std::string Budget::reason() const {
  MutexLock lock(&mutex_);
  return reason_;
}

}  // namespace ar3l::labeler

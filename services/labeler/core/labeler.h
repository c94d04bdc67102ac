// The labeler core: a set of backends, image preparation for the APIs, the response cache and
// the budget. It knows nothing of gRPC; the LabelerService handlers, the pull loop, `batch` and
// `eval` all go through LabelPair.
#pragma once

#include <atomic>
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "common/image.h"
#include "common/mutex.h"
#include "common/status.h"
#include "services/labeler/core/backends.h"
#include "services/labeler/core/limits.h"

namespace ar3l::storage {
class Database;
}

namespace ar3l::labeler {

struct LabelerOptions {
  // Images sent to a VLM are shrunk to this longer side (aspect kept; never enlarged). 0 = as
  // given. An image already PNG/JPEG within the limit is sent byte for byte.
  uint32_t max_image_side = 512;
  ImageEncoding reencode_as = ImageEncoding::kPng;  // for raw frames and shrunk images
  int jpeg_quality = 90;
  DecodeLimits decode_limits;
  uint64_t max_queries = 0;  // VLM queries this run may make; 0 = no cap
  uint64_t max_tokens = 0;   // input + output tokens this run may use; 0 = no cap
  size_t max_goal_bytes = 4096;
  // Ask every pair in both orders and keep the label only when the answers agree
  // (services/labeler/core/double_check.h). Two conversations per pair, each cached.
  bool double_check = false;
};

struct PairRequest {
  std::string goal;
  ImageView first;
  ImageView second;
  std::string backend;       // empty: the first configured backend
  std::string prompt_style;  // empty: the backend's style
  std::optional<double> ground_truth_first;
  std::optional<double> ground_truth_second;
  bool bypass_cache = false;
  const std::atomic<bool>* cancel = nullptr;  // set by the caller to abandon the call
};

struct PairResult {
  std::optional<int> label;  // 1 / 0 / -1; unset: see invalid_reason
  std::string invalid_reason;
  std::vector<std::string> raw_answers;
  std::string source_backend;
  std::string model;
  std::string prompt_style;
  uint32_t latency_ms = 0;  // 0 when cached
  uint32_t input_tokens = 0;
  uint32_t output_tokens = 0;
  bool cached = false;
  uint32_t attempts = 0;
  // Asked in both orders (--double-check); raw_answers holds both, each marked with its order.
  bool double_checked = false;
  // The two orders disagreed: no label, invalid_reason starts "inconsistent:".
  bool inconsistent = false;
};

// Labeler-wide counters (the pull loop fills the reward-server ones).
struct LabelerCounters {
  std::atomic<uint64_t> queries_leased{0};
  std::atomic<uint64_t> labels_accepted{0};
  std::atomic<uint64_t> labels_duplicate{0};
  std::atomic<uint64_t> labels_rejected{0};
  std::atomic<uint64_t> queries_failed{0};
  std::atomic<uint64_t> label_pair_calls{0};
  std::atomic<uint64_t> cache_hits{0};
  std::atomic<uint64_t> cache_misses{0};
  std::atomic<int64_t> in_flight{0};
  std::atomic<uint64_t> labels_second_better{0};
  std::atomic<uint64_t> labels_first_better{0};
  std::atomic<uint64_t> labels_equal{0};
  std::atomic<uint64_t> inconsistent_answers{0};  // double check: the orders disagreed
};

class Labeler {
 public:
  // Backends are addressed by kind ("gemini", ...): one of each kind at most
  // (INVALID_ARGUMENT otherwise). `cache` may be null (no response cache); it must outlive
  // the labeler.
  static StatusOr<std::unique_ptr<Labeler>> Create(LabelerOptions options,
                                                   std::vector<BackendConfig> backends,
                                                   storage::Database* cache);

  // Labels one pair (see LabelerService.LabelPair for the error codes); with
  // options().double_check in both orders. Thread-safe.
  StatusOr<PairResult> LabelPair(const PairRequest& request);

  const LabelerOptions& options() const { return options_; }
  const Budget& budget() const { return budget_; }
  LabelerCounters& counters() { return counters_; }
  const LabelerCounters& counters() const { return counters_; }
  const std::vector<std::unique_ptr<Backend>>& backends() const { return backends_; }
  const Backend* FindBackend(const std::string& kind) const;
  int64_t start_unix_ms() const { return start_unix_ms_; }

  // Wakes every wait (rate limiter, backoff) so that cancelled calls return promptly.
  void WakeAll();

  // The cache key of a pair (exposed for tests): SHA-256 over backend kind, model, prompt
  // style, goal, the request parameters that change the answer, and the SHA-256 of both
  // images as sent.
  static std::string CacheKey(const BackendConfig& backend, PromptStyle style,
                              const std::string& goal, const VlmImage& first,
                              const VlmImage& second);

 private:
  Labeler(LabelerOptions options, std::vector<std::unique_ptr<Backend>> backends,
          storage::Database* cache);

  // One caller at a time asks the VLM about a given cache key; the ticket's owner releases the
  // key (and wakes the waiters) when it goes out of scope, after the answer is cached.
  struct InFlightTicket {
    InFlightTicket(Labeler* labeler, std::string key, bool owner)
        : labeler_(labeler), key(std::move(key)), owner(owner) {}
    InFlightTicket(InFlightTicket&& other) noexcept
        : labeler_(std::exchange(other.labeler_, nullptr)),
          key(std::move(other.key)),
          owner(other.owner) {}
    InFlightTicket& operator=(InFlightTicket&&) = delete;
    ~InFlightTicket();
    Labeler* labeler_;
    std::string key;
    bool owner;
  };
  InFlightTicket TakeTicket(const std::string& key, const std::atomic<bool>* cancel);
  // A request checked and its images prepared for the API.
  struct PreparedPair {
    Backend* backend = nullptr;
    PromptStyle style = PromptStyle::kS1;
    VlmImage first;
    VlmImage second;
  };
  StatusOr<PreparedPair> Prepare(const PairRequest& request) const;
  // One conversation about the pair, in the given order (`swapped`: second as Image 1): the
  // cache, the budget, the backend. Counts no label (LabelPair does, once per pair).
  StatusOr<PairResult> AskOnce(const PairRequest& request, const PreparedPair& pair, bool swapped);
  // The swapped question after `asked`, and the double-checked result.
  StatusOr<PairResult> DoubleCheck(const PairRequest& request, const PreparedPair& pair,
                                   PairResult asked);
  // Fills `result` from the cache; false on a miss.
  bool FromCache(const std::string& key, PromptStyle style, PairResult& result);

  // The image as the API will get it. INVALID_ARGUMENT naming `which`.
  StatusOr<VlmImage> PrepareImage(const ImageView& image, const char* which) const;
  void CountLabel(const PairResult& result);

  const LabelerOptions options_;
  const std::vector<std::unique_ptr<Backend>> backends_;
  storage::Database* const cache_;
  Budget budget_;
  LabelerCounters counters_;
  const int64_t start_unix_ms_;
  Mutex in_flight_mutex_;
  CondVar in_flight_done_;
  // Cache keys being asked of a VLM right now.
  std::set<std::string> in_flight_keys_ AR3L_GUARDED_BY(in_flight_mutex_);
};

}  // namespace ar3l::labeler

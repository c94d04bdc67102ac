// One interface over the ways to get a preference label: the VLM HTTP APIs (gemini, openai,
// anthropic) and the scripted teacher. A backend runs one pair's whole conversation (one turn
// per prompt stage), with its own rate limiter and retry policy, and keeps its own counters.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "common/mutex.h"
#include "common/status.h"
#include "services/labeler/core/http_client.h"
#include "services/labeler/core/limits.h"
#include "services/labeler/core/prompts.h"
#include "services/labeler/core/scripted_teacher.h"
#include "services/labeler/core/vlm_wire.h"

namespace ar3l::labeler {

struct BackendConfig {
  std::string kind = "scripted";  // "gemini" | "openai" | "anthropic" | "scripted"
  std::string model;              // required for VLM backends, e.g. "gemini-2.0-flash"
  std::string base_url;           // empty: the provider's public endpoint
  std::string api_key;            // resolved from --api-key-env / --api-key-file; never logged
  PromptStyle prompt_style = PromptStyle::kS1;
  int max_output_tokens = 512;  // per turn; CoT and two-stage answers need room
  double temperature = 0;
  std::string system_prompt;       // empty: none (the paper sends none)
  std::string image_detail;        // OpenAI image detail: "low" | "high" | "auto"; empty: not sent
  double requests_per_minute = 0;  // 0 = unlimited
  double tokens_per_minute = 0;    // 0 = unlimited
  RetryPolicy retry;
  HttpClientOptions http;
  ScriptedTeacherOptions scripted;
};

// INVALID_ARGUMENT naming the bad field.
Status ValidateBackendConfig(const BackendConfig& config);

struct PairTask {
  std::string goal;
  const VlmImage* first = nullptr;  // as the API will receive it (already re-encoded)
  const VlmImage* second = nullptr;
  PromptStyle prompt_style = PromptStyle::kS1;
  std::optional<double> ground_truth_first;
  std::optional<double> ground_truth_second;
  const std::atomic<bool>* cancel = nullptr;
  Budget* budget = nullptr;  // charged with every reply's tokens, failed conversations too
};

struct PairAnswer {
  std::vector<std::string> raw_answers;  // one per model turn
  std::optional<int> label;              // unset: see invalid_reason
  std::string invalid_reason;            // "unparseable answer ...", "safety block (SAFETY)", ...
  uint32_t input_tokens = 0;
  uint32_t output_tokens = 0;
  uint32_t attempts = 0;  // HTTP attempts, retries included
};

// Counters since start; what GetLabelerStats reports per backend.
struct BackendCounters {
  std::atomic<uint64_t> requests{0};
  std::atomic<uint64_t> labels{0};
  std::atomic<uint64_t> invalid_answers{0};
  std::atomic<uint64_t> failures{0};
  std::atomic<uint64_t> retries{0};
  std::atomic<uint64_t> rate_limited{0};
  std::atomic<uint64_t> input_tokens{0};
  std::atomic<uint64_t> output_tokens{0};
  std::atomic<uint64_t> latency_ms_sum{0};
};

class Backend {
 public:
  virtual ~Backend() = default;

  // Runs the conversation for one pair. An answer without a label (unparseable, safety block,
  // scripted skip) is a value, not an error. Errors: FAILED_PRECONDITION (backend paused after
  // a bad key / billing / unknown model; scripted without ground truth), RESOURCE_EXHAUSTED
  // (quota, or a reply over --max-response-bytes), UNAVAILABLE (retry cap reached),
  // DEADLINE_EXCEEDED (slower than the timeout), INVALID_ARGUMENT (the API rejected this request),
  // CANCELLED (shutdown).
  virtual StatusOr<PairAnswer> Ask(const PairTask& task) = 0;

  const BackendConfig& config() const { return config_; }
  BackendCounters& counters() { return counters_; }
  const BackendCounters& counters() const { return counters_; }
  bool paused() const { return paused_.load(); }
  std::string pause_reason() const;
  // Wakes anything waiting on this backend's rate limiter or backoff (for shutdown).
  virtual void WakeAll() {}

 protected:
  explicit Backend(BackendConfig config) : config_(std::move(config)) {}
  void Pause(const std::string& reason);

  BackendConfig config_;
  BackendCounters counters_;

 private:
  std::atomic<bool> paused_{false};
  mutable Mutex pause_mutex_;
  std::string pause_reason_ AR3L_GUARDED_BY(pause_mutex_);
};

// The backend for `config.kind`. INVALID_ARGUMENT for a bad config.
StatusOr<std::unique_ptr<Backend>> MakeBackend(BackendConfig config);

}  // namespace ar3l::labeler

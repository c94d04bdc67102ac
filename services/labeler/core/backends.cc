#include "services/labeler/core/backends.h"

#include <cmath>
#include <thread>

#include "services/labeler/core/answer_parser.h"

namespace ar3l::labeler {
namespace {

// Sleeps `duration`, waking early when `cancel` becomes true. false if cancelled.
bool SleepUnlessCancelled(std::chrono::milliseconds duration, const std::atomic<bool>* cancel) {
  const Clock::time_point end = Clock::now() + duration;
  while (Clock::now() < end) {
    if (cancel != nullptr && cancel->load()) return false;
    std::this_thread::sleep_for(
        std::min<Clock::duration>(end - Clock::now(), std::chrono::milliseconds(50)));
  }
  return cancel == nullptr || !cancel->load();
}

// A rough prompt-size guess for the token bucket before the API tells the real count: images
// at ~260 tokens each (Gemini's per-image figure at <= 384 px; larger images cost more, and the
// limiter settles the difference afterwards) plus ~4 characters per text token.
uint32_t EstimateTokens(const ChatRequest& request) {
  size_t text = 0;
  for (const ChatTurn& turn : request.turns) text += turn.text.size();
  return static_cast<uint32_t>(2 * 260 + text / 4 + request.max_output_tokens);
}

class VlmBackend final : public Backend {
 public:
  VlmBackend(BackendConfig config, std::unique_ptr<WireFormat> format)
      : Backend(std::move(config)),
        format_(std::move(format)),
        base_url_(config_.base_url.empty() ? format_->default_base_url() : config_.base_url),
        http_(config_.http),
        limiter_(config_.requests_per_minute, config_.tokens_per_minute),
        rng_(std::random_device{}()) {}

  StatusOr<PairAnswer> Ask(const PairTask& task) override {
    if (paused()) return PausedError();
    PairAnswer answer;
    ChatRequest request;
    request.model = config_.model;
    request.first = task.first;
    request.second = task.second;
    request.max_output_tokens = config_.max_output_tokens;
    request.temperature = config_.temperature;
    request.system_prompt = config_.system_prompt;
    request.image_detail = config_.image_detail;
    for (const std::string& user_turn : UserTurns(task.prompt_style, task.goal)) {
      request.turns.push_back({false, user_turn});
      StatusOr<ChatReply> reply = CallWithRetries(request, task.cancel, task.budget, answer);
      if (!reply.ok()) return reply.status();
      if (reply->blocked) {
        answer.raw_answers.push_back(reply->text);
        answer.invalid_reason = "safety block (" + reply->block_reason + ")";
        return answer;
      }
      answer.raw_answers.push_back(reply->text);
      request.turns.push_back({true, reply->text});
    }
    const ParsedAnswer parsed = ParseAnswer(answer.raw_answers.back(), task.prompt_style);
    answer.label = parsed.label;
    answer.invalid_reason = parsed.invalid_reason;
    return answer;
  }

  void WakeAll() override { limiter_.WakeAll(); }

 private:
  Status PausedError() const {
    return FailedPreconditionError("backend " + config_.kind + " is paused: " + pause_reason());
  }

  // One turn: rate limit, POST, classify; retryable failures are retried per the policy.
  StatusOr<ChatReply> CallWithRetries(const ChatRequest& request, const std::atomic<bool>* cancel,
                                      Budget* budget, PairAnswer& answer) {
    const HttpPost post = format_->BuildRequest(request, base_url_, config_.api_key);
    const uint32_t estimate = EstimateTokens(request);
    Status last_error = UnavailableError("no attempt made");
    for (int attempt = 1; attempt <= config_.retry.max_attempts; ++attempt) {
      if (paused()) return PausedError();
      if (!limiter_.Acquire(estimate, cancel)) return CancelledError("labeler shutting down");
      ++answer.attempts;
      counters_.requests.fetch_add(1);
      std::optional<std::chrono::milliseconds> hint;
      StatusOr<HttpReply> http = http_.Post(post, cancel);
      if (!http.ok()) {
        limiter_.Settle(estimate, 0);
        if (http.status().code() == StatusCode::kCancelled) return http.status();
        last_error = Status(http.status().code(),
                            wire::RedactSecrets(http.status().message(), config_.api_key));
        // A body over --max-response-bytes would most likely come back as big: fail the query.
        if (http.status().code() == StatusCode::kResourceExhausted) {
          return Status(last_error.code(), "backend " + config_.kind + ": " + last_error.message());
        }
      } else {
        ChatReply reply = format_->ParseReply(*http);
        const uint32_t tokens = reply.input_tokens + reply.output_tokens;
        limiter_.Settle(estimate, tokens);
        answer.input_tokens += reply.input_tokens;
        answer.output_tokens += reply.output_tokens;
        counters_.input_tokens.fetch_add(reply.input_tokens);
        counters_.output_tokens.fetch_add(reply.output_tokens);
        if (budget != nullptr) budget->AddTokens(tokens);
        if (reply.rate_limited) counters_.rate_limited.fetch_add(1);
        const std::string reason = wire::RedactSecrets(reply.failure_reason, config_.api_key);
        switch (reply.failure) {
          case Failure::kNone: return reply;
          case Failure::kBackendPaused:
            Pause(reason);
            return Status(reply.failure_code, "backend " + config_.kind + ": " + reason);
          case Failure::kQueryFailed:
            return Status(reply.failure_code, "backend " + config_.kind + ": " + reason);
          case Failure::kRetryable: break;
        }
        last_error = Status(reply.failure_code, reason);
        hint = reply.retry_after;
        if (hint && *hint > config_.retry.max_server_hint) {
          return Status(reply.failure_code,
                        "backend " + config_.kind + ": " + reason + "; the server asks to wait " +
                            std::to_string(hint->count() / 1000) + " s, over the " +
                            std::to_string(config_.retry.max_server_hint.count() / 1000) +
                            " s retry limit");
        }
        // A rate limit applies to every request of this backend, not only this one.
        if (hint && reply.rate_limited) limiter_.HoldUntil(Clock::now() + *hint);
      }
      if (attempt == config_.retry.max_attempts) break;
      std::chrono::milliseconds wait;
      {
        MutexLock lock(&rng_mutex_);
        wait = config_.retry.Backoff(attempt, hint, rng_);
      }
      counters_.retries.fetch_add(1);
      if (!SleepUnlessCancelled(wait, cancel)) return CancelledError("labeler shutting down");
    }
    return Status(last_error.code(), "backend " + config_.kind + ": gave up after " +
                                         std::to_string(config_.retry.max_attempts) +
                                         " attempts; last error: " + last_error.message());
  }

  std::unique_ptr<WireFormat> format_;
  const std::string base_url_;
  HttpClient http_;
  RateLimiter limiter_;
  Mutex rng_mutex_;
  std::mt19937_64 rng_ AR3L_GUARDED_BY(rng_mutex_);
};

class ScriptedBackend final : public Backend {
 public:
  explicit ScriptedBackend(BackendConfig config)
      : Backend(std::move(config)), teacher_(config_.scripted) {}

  StatusOr<PairAnswer> Ask(const PairTask& task) override {
    StatusOr<ScriptedAnswer> scripted =
        teacher_.Label(task.ground_truth_first, task.ground_truth_second);
    if (!scripted.ok()) return scripted.status();
    PairAnswer answer;
    answer.raw_answers.push_back(scripted->rationale);
    answer.label = scripted->label;
    answer.invalid_reason = scripted->skip_reason;
    return answer;
  }

 private:
  ScriptedTeacher teacher_;
};

}  // namespace

std::string Backend::pause_reason() const {
  MutexLock lock(&pause_mutex_);
  return pause_reason_;
}

void Backend::Pause(const std::string& reason) {
  MutexLock lock(&pause_mutex_);
  if (paused_.load()) return;
  pause_reason_ = reason;
  paused_.store(true);
}

Status ValidateBackendConfig(const BackendConfig& config) {
  if (config.kind == "scripted") return ValidateScriptedTeacherOptions(config.scripted);
  if (config.kind != "gemini" && config.kind != "openai" && config.kind != "anthropic") {
    return InvalidArgumentError("backend: unknown kind \"" + config.kind +
                                "\" (expected gemini, openai, anthropic or scripted)");
  }
  if (config.model.empty())
    return InvalidArgumentError("backend " + config.kind + ": --model is required");
  if (config.model.find_first_of("/?#") != std::string::npos && config.kind == "gemini") {
    return InvalidArgumentError("backend gemini: model name must not contain '/', '?' or '#'");
  }
  if (config.max_output_tokens < 1 || config.max_output_tokens > 65536) {
    return InvalidArgumentError("backend " + config.kind +
                                ": max output tokens must be in [1, 65536]");
  }
  if (!(config.temperature >= 0 && config.temperature <= 2)) {
    return InvalidArgumentError("backend " + config.kind + ": temperature must be in [0, 2]");
  }
  if (config.requests_per_minute < 0 || config.tokens_per_minute < 0) {
    return InvalidArgumentError("backend " + config.kind + ": rate limits must be >= 0");
  }
  if (config.retry.max_attempts < 1 || config.retry.max_attempts > 100) {
    return InvalidArgumentError("backend " + config.kind + ": max attempts must be in [1, 100]");
  }
  if (!config.image_detail.empty() && config.image_detail != "low" &&
      config.image_detail != "high" && config.image_detail != "auto") {
    return InvalidArgumentError("backend " + config.kind +
                                ": image detail must be low, high or auto");
  }
  if (!config.base_url.empty() && config.base_url.rfind("http://", 0) != 0 &&
      config.base_url.rfind("https://", 0) != 0) {
    return InvalidArgumentError("backend " + config.kind +
                                ": --base-url must start with http:// or https://");
  }
  return Status::Ok();
}

StatusOr<std::unique_ptr<Backend>> MakeBackend(BackendConfig config) {
  AR3L_RETURN_IF_ERROR(ValidateBackendConfig(config));
  if (config.kind == "scripted") {
    return std::unique_ptr<Backend>(std::make_unique<ScriptedBackend>(std::move(config)));
  }
  StatusOr<std::unique_ptr<WireFormat>> format = MakeWireFormat(config.kind);
  if (!format.ok()) return format.status();
  return std::unique_ptr<Backend>(
      std::make_unique<VlmBackend>(std::move(config), std::move(*format)));
}

}  // namespace ar3l::labeler

#include "services/labeler/serve/labeler_service.h"

#include <thread>

#include "services/server_support/grpc_support.h"
#include "services/server_support/proto_image.h"

namespace ar3l::labeler {
namespace {

const char* CodeName(grpc::StatusCode code) {
  switch (code) {
    case grpc::StatusCode::OK: return "OK";
    case grpc::StatusCode::CANCELLED: return "CANCELLED";
    case grpc::StatusCode::INVALID_ARGUMENT: return "INVALID_ARGUMENT";
    case grpc::StatusCode::DEADLINE_EXCEEDED: return "DEADLINE_EXCEEDED";
    case grpc::StatusCode::FAILED_PRECONDITION: return "FAILED_PRECONDITION";
    case grpc::StatusCode::RESOURCE_EXHAUSTED: return "RESOURCE_EXHAUSTED";
    case grpc::StatusCode::UNAUTHENTICATED: return "UNAUTHENTICATED";
    case grpc::StatusCode::UNAVAILABLE: return "UNAVAILABLE";
    case grpc::StatusCode::INTERNAL: return "INTERNAL";
    default: return "OTHER";
  }
}

// Cancels the labeler call when the client goes away or its deadline passes.
class CallCancel {
 public:
  explicit CallCancel(grpc::ServerContext* context) : context_(context) {}
  bool Poll() {
    if (context_->IsCancelled()) cancelled_.store(true);
    return cancelled_.load();
  }
  std::atomic<bool>* flag() { return &cancelled_; }

 private:
  grpc::ServerContext* context_;
  std::atomic<bool> cancelled_{false};
};

}  // namespace

LabelerServiceImpl::LabelerServiceImpl(Labeler* labeler, MetricsRegistry* metrics,
                                       std::string auth_token)
    : labeler_(labeler), auth_token_(std::move(auth_token)) {
  auto family =
      metrics->AddCounter("ar3l_labeler_grpc_requests_total",
                          "LabelerService calls by RPC and status code.", {"rpc", "code"});
  if (family.ok()) requests_ = *family;
}

grpc::Status LabelerServiceImpl::LabelPair(grpc::ServerContext* context,
                                           const v1::LabelPairRequest* request,
                                           v1::LabelPairResponse* response) {
  grpc::Status status = CheckBearerToken(*context, auth_token_);
  if (status.ok()) {
    labeler_->counters().label_pair_calls.fetch_add(1);
    auto first = ViewOfProtoImage(request->first(), "first");
    auto second = ViewOfProtoImage(request->second(), "second");
    if (!request->has_first() || !request->has_second()) {
      status = grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                            std::string(request->has_first() ? "second" : "first") + ": required");
    } else if (!first.ok() || !second.ok()) {
      status = ToGrpcStatus(first.ok() ? second.status() : first.status());
    } else {
      PairRequest pair;
      pair.goal = request->goal();
      pair.first = *first;
      pair.second = *second;
      pair.backend = request->backend();
      pair.prompt_style = request->prompt_style();
      if (request->has_ground_truth_first())
        pair.ground_truth_first = request->ground_truth_first();
      if (request->has_ground_truth_second())
        pair.ground_truth_second = request->ground_truth_second();
      pair.bypass_cache = request->bypass_cache();
      // The client's deadline or cancellation ends the VLM call too (checked by the HTTP
      // client's progress callback and the backoff sleeps).
      CallCancel cancel(context);
      std::atomic<bool> done{false};
      std::thread watcher([&] {
        while (!done.load() && !cancel.Poll())
          std::this_thread::sleep_for(std::chrono::milliseconds(20));
      });
      pair.cancel = cancel.flag();
      StatusOr<PairResult> result = labeler_->LabelPair(pair);
      done.store(true);
      watcher.join();
      if (!result.ok()) {
        status = ToGrpcStatus(result.status());
        if (result.status().code() == StatusCode::kCancelled && context->IsCancelled()) {
          status =
              grpc::Status(grpc::StatusCode::DEADLINE_EXCEEDED,
                           "the call was cancelled or its deadline passed while the VLM answered");
        }
      } else {
        if (result->label) response->set_label(*result->label);
        response->set_invalid_reason(result->invalid_reason);
        for (const std::string& answer : result->raw_answers) response->add_raw_answers(answer);
        response->set_source_backend(result->source_backend);
        response->set_model(result->model);
        response->set_prompt_style(result->prompt_style);
        response->set_latency_ms(result->latency_ms);
        response->set_input_tokens(result->input_tokens);
        response->set_output_tokens(result->output_tokens);
        response->set_cached(result->cached);
        response->set_attempts(result->attempts);
        response->set_double_checked(result->double_checked);
        response->set_inconsistent(result->inconsistent);
      }
    }
  }
  if (requests_ != nullptr)
    requests_->WithLabels({"LabelPair", CodeName(status.error_code())}).Increment();
  return status;
}

grpc::Status LabelerServiceImpl::GetLabelerStats(grpc::ServerContext* context,
                                                 const v1::GetLabelerStatsRequest*,
                                                 v1::LabelerStats* response) {
  grpc::Status status = CheckBearerToken(*context, auth_token_);
  if (status.ok()) StatsToProto(*labeler_, response);
  if (requests_ != nullptr) {
    requests_->WithLabels({"GetLabelerStats", CodeName(status.error_code())}).Increment();
  }
  return status;
}

void StatsToProto(const Labeler& labeler, v1::LabelerStats* out) {
  const LabelerCounters& c = labeler.counters();
  out->set_start_unix_ms(labeler.start_unix_ms());
  out->set_queries_leased(c.queries_leased.load());
  out->set_labels_accepted(c.labels_accepted.load());
  out->set_labels_duplicate(c.labels_duplicate.load());
  out->set_labels_rejected(c.labels_rejected.load());
  out->set_queries_failed(c.queries_failed.load());
  out->set_label_pair_calls(c.label_pair_calls.load());
  out->set_cache_hits(c.cache_hits.load());
  out->set_cache_misses(c.cache_misses.load());
  out->set_in_flight(static_cast<uint32_t>(std::max<int64_t>(0, c.in_flight.load())));
  out->set_labels_second_better(c.labels_second_better.load());
  out->set_labels_first_better(c.labels_first_better.load());
  out->set_labels_equal(c.labels_equal.load());
  out->set_max_queries(labeler.budget().max_queries());
  out->set_max_tokens(labeler.budget().max_tokens());
  out->set_budget_exhausted(labeler.budget().exhausted());
  out->set_budget_reason(labeler.budget().reason());
  out->set_double_check(labeler.options().double_check);
  out->set_inconsistent_answers(c.inconsistent_answers.load());
  for (const auto& backend : labeler.backends()) {
    const BackendCounters& b = backend->counters();
    v1::BackendStats* stats = out->add_backends();
    stats->set_backend(backend->config().kind);
    stats->set_model(backend->config().model);
    stats->set_prompt_style(PromptStyleName(backend->config().prompt_style));
    stats->set_requests(b.requests.load());
    stats->set_labels(b.labels.load());
    stats->set_invalid_answers(b.invalid_answers.load());
    stats->set_failures(b.failures.load());
    stats->set_retries(b.retries.load());
    stats->set_rate_limited(b.rate_limited.load());
    stats->set_input_tokens(b.input_tokens.load());
    stats->set_output_tokens(b.output_tokens.load());
    stats->set_latency_ms_sum(b.latency_ms_sum.load());
    stats->set_paused(backend->paused());
    stats->set_pause_reason(backend->pause_reason());
  }
}

void RegisterLabelerMetrics(const Labeler* labeler, MetricsRegistry* metrics) {
  const LabelerCounters* c = &labeler->counters();
  auto add = [&](MetricType type, const char* name, const char* help,
                 std::function<double()> read) {
    (void)metrics->AddCallbackFamily(type, name, help, {}, [read] {
      return std::vector<LabeledValue>{{{}, read()}};
    });
  };
  add(MetricType::kCounter, "ar3l_labeler_queries_leased_total",
      "Queries leased from reward servers.", [c] { return double(c->queries_leased.load()); });
  add(MetricType::kCounter, "ar3l_labeler_queries_failed_total", "Queries given back unlabelled.",
      [c] { return double(c->queries_failed.load()); });
  add(MetricType::kCounter, "ar3l_labeler_cache_hits_total", "Answers found in the response cache.",
      [c] { return double(c->cache_hits.load()); });
  add(MetricType::kCounter, "ar3l_labeler_cache_misses_total", "Answers not in the cache.",
      [c] { return double(c->cache_misses.load()); });
  add(MetricType::kCounter, "ar3l_labeler_inconsistent_answers_total",
      "Pairs whose two orders disagreed under --double-check (given no label).",
      [c] { return double(c->inconsistent_answers.load()); });
  add(MetricType::kGauge, "ar3l_labeler_in_flight", "Pairs being labelled right now.",
      [c] { return double(c->in_flight.load()); });
  add(MetricType::kGauge, "ar3l_labeler_budget_exhausted", "1 once a budget cap was reached.",
      [labeler] { return labeler->budget().exhausted() ? 1.0 : 0.0; });
  (void)metrics->AddCallbackFamily(
      MetricType::kCounter, "ar3l_labeler_labels_delivered_total",
      "Labels sent to reward servers, by the server's outcome.", {"outcome"}, [c] {
        return std::vector<LabeledValue>{{{"accepted"}, double(c->labels_accepted.load())},
                                         {{"duplicate"}, double(c->labels_duplicate.load())},
                                         {{"rejected"}, double(c->labels_rejected.load())}};
      });
  auto per_backend = [labeler](auto read) {
    std::vector<LabeledValue> out;
    for (const auto& backend : labeler->backends()) {
      out.push_back({{backend->config().kind, backend->config().model}, read(*backend)});
    }
    return out;
  };
  struct Family {
    const char* name;
    const char* help;
    std::function<double(const Backend&)> read;
    MetricType type;
  };
  const std::vector<Family> families = {
      {"ar3l_labeler_vlm_requests_total", "HTTP requests sent (every attempt).",
       [](const Backend& b) { return double(b.counters().requests.load()); }, MetricType::kCounter},
      {"ar3l_labeler_labels_total", "Pairs answered with a valid label.",
       [](const Backend& b) { return double(b.counters().labels.load()); }, MetricType::kCounter},
      {"ar3l_labeler_invalid_answers_total",
       "Answers without a label (unparseable, blocked, skip).",
       [](const Backend& b) { return double(b.counters().invalid_answers.load()); },
       MetricType::kCounter},
      {"ar3l_labeler_failures_total", "Pairs that failed for good.",
       [](const Backend& b) { return double(b.counters().failures.load()); }, MetricType::kCounter},
      {"ar3l_labeler_retries_total", "Retries after retryable errors.",
       [](const Backend& b) { return double(b.counters().retries.load()); }, MetricType::kCounter},
      {"ar3l_labeler_rate_limited_total", "HTTP 429 responses.",
       [](const Backend& b) { return double(b.counters().rate_limited.load()); },
       MetricType::kCounter},
      {"ar3l_labeler_input_tokens_total", "Prompt tokens billed.",
       [](const Backend& b) { return double(b.counters().input_tokens.load()); },
       MetricType::kCounter},
      {"ar3l_labeler_output_tokens_total", "Output tokens billed.",
       [](const Backend& b) { return double(b.counters().output_tokens.load()); },
       MetricType::kCounter},
      {"ar3l_labeler_backend_paused", "1 while the backend is paused after a non-retryable error.",
       [](const Backend& b) { return b.paused() ? 1.0 : 0.0; }, MetricType::kGauge},
  };
  for (const Family& family : families) {
    auto read = family.read;
    (void)metrics->AddCallbackFamily(family.type, family.name, family.help, {"backend", "model"},
                                     [per_backend, read] { return per_backend(read); });
  }
}

}  // namespace ar3l::labeler

#include "services/reward/server/service_metrics.h"

#include <cmath>
#include <utility>
#include <vector>

namespace ar3l::reward::server {
namespace {

double Seconds(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

}  // namespace

ServiceMetrics::ServiceMetrics(MetricsRegistry* registry, SessionManager* manager) {
  if (registry == nullptr) return;
  auto requests = registry->AddCounter("ar3l_requests_total", "RPCs by method and status code.",
                                       {"rpc", "code"});
  auto latency = registry->AddHistogram("ar3l_request_duration_seconds", "RPC latency.",
                                        *ExponentialBuckets(0.0001, 2, 17), {"rpc"});
  auto frames = registry->AddCounter("ar3l_frames_total", "Observations rewarded.");
  auto frame_errors = registry->AddCounter("ar3l_frame_errors_total", "Observations rejected.");
  auto relabel_frames =
      registry->AddCounter("ar3l_relabel_frames_total", "Observations rewarded by RelabelRewards.");
  auto labels =
      registry->AddCounter("ar3l_labels_total", "Labels ingested by outcome.", {"outcome"});
  if (requests.ok()) requests_ = *requests;
  if (latency.ok()) latency_ = *latency;
  if (frames.ok()) frames_ = &(*frames)->WithLabels({});
  if (frame_errors.ok()) frame_errors_ = &(*frame_errors)->WithLabels({});
  if (relabel_frames.ok()) relabel_frames_ = &(*relabel_frames)->WithLabels({});
  if (labels.ok()) labels_ = *labels;
  RegisterSessionFamilies(registry, manager);
}

void ServiceMetrics::RegisterSessionFamilies(MetricsRegistry* registry, SessionManager* manager) {
  (void)registry->AddCallbackFamily(MetricType::kGauge, "ar3l_queries", "Queries by status.",
                                    {"status"}, [manager] {
                                      std::vector<LabeledValue> out;
                                      auto counts = manager->CountQueries(std::nullopt);
                                      if (!counts.ok()) return out;
                                      out.push_back({{"pending"}, double(counts->pending)});
                                      out.push_back({{"leased"}, double(counts->leased)});
                                      out.push_back({{"labelled"}, double(counts->labelled)});
                                      out.push_back({{"failed"}, double(counts->failed)});
                                      return out;
                                    });
  // One value per session, read when scraped.
  auto per_session = [registry, manager](MetricType type, const char* name, const char* help,
                                         double (*value)(const Session&)) {
    (void)registry->AddCallbackFamily(type, name, help, {"session"}, [manager, value] {
      std::vector<LabeledValue> out;
      for (const auto& s : manager->List()) out.push_back({{s->id()}, value(*s)});
      return out;
    });
  };
  // One value per session and model (absolute, relative) of the last training round.
  auto per_model = [registry, manager](const char* name, const char* help,
                                       double TrainingMetrics::*absolute,
                                       double TrainingMetrics::*relative) {
    (void)registry->AddCallbackFamily(MetricType::kGauge, name, help, {"session", "model"},
                                      [manager, absolute, relative] {
                                        std::vector<LabeledValue> out;
                                        for (const auto& s : manager->List()) {
                                          const TrainingMetrics m = s->models()->metrics();
                                          out.push_back({{s->id(), "absolute"}, m.*absolute});
                                          out.push_back({{s->id(), "relative"}, m.*relative});
                                        }
                                        return out;
                                      });
  };
  per_session(MetricType::kGauge, "ar3l_model_version", "Model version served, by session.",
              [](const Session& s) { return double(s.models()->version()); });
  per_model("ar3l_training_loss", "Mean training loss of the last round.",
            &TrainingMetrics::absolute_loss, &TrainingMetrics::relative_loss);
  per_model("ar3l_training_accuracy", "Training pair accuracy of the last round.",
            &TrainingMetrics::absolute_accuracy, &TrainingMetrics::relative_accuracy);
  per_session(MetricType::kCounter, "ar3l_train_updates_dropped_total",
              "Scheduled online updates dropped because training fell too far behind.",
              [](const Session& s) { return double(s.counters().train_updates_dropped); });
  per_session(MetricType::kCounter, "ar3l_labels_used", "Labels in each session's training set.",
              [](const Session& s) { return double(s.counters().labels_loaded); });
  per_model("ar3l_audit_accuracy",
            "Accuracy of the served models on the session's audit set (labels never trained on); "
            "0 until measured.",
            &TrainingMetrics::audit_absolute_accuracy, &TrainingMetrics::audit_relative_accuracy);
  per_session(MetricType::kGauge, "ar3l_audit_pairs",
              "Audit pairs the served models' audit accuracy was measured on.",
              [](const Session& s) { return double(s.models()->metrics().audit_pairs); });
  per_session(MetricType::kGauge, "ar3l_labels_audit",
              "Labels held out as each session's audit set.",
              [](const Session& s) { return double(s.counters().labels_audit); });
  per_session(
      MetricType::kGauge, "ar3l_teacher_accuracy",
      "Share of labels agreeing with the frames' ground truth, over the labels whose frames "
      "carry different ground truths (NaN when none do).",
      [](const Session& s) {
        const SessionCounters c = s.counters();
        return c.labels_with_ground_truth == 0
                   ? std::nan("")
                   : double(c.labels_agreeing_ground_truth) / c.labels_with_ground_truth;
      });
  // One counter per session split two ways by `label`: the two values from a session's counters.
  using Split = std::pair<double, double> (*)(const SessionCounters&);
  auto per_session_split = [registry, manager](const char* name, const char* help,
                                               const char* label, const char* first,
                                               const char* second, Split values) {
    (void)registry->AddCallbackFamily(MetricType::kCounter, name, help, {"session", label},
                                      [manager, first, second, values] {
                                        std::vector<LabeledValue> out;
                                        for (const auto& s : manager->List()) {
                                          const auto [a, b] = values(s->counters());
                                          out.push_back({{s->id(), first}, a});
                                          out.push_back({{s->id(), second}, b});
                                        }
                                        return out;
                                      });
  };
  per_session_split(
      "ar3l_queries_sampled_total",
      "Queries sampled, by how they were chosen: the active strategy's score, or a uniform draw.",
      "selected_by", "active", "uniform", [](const SessionCounters& c) {
        return std::make_pair(double(c.queries_sampled_active),
                              double(c.queries_sampled - c.queries_sampled_active));
      });
  per_session(MetricType::kCounter, "ar3l_query_scoring_seconds_total",
              "Time the session's worker spent scoring candidate query pairs.",
              [](const Session& s) { return s.counters().query_scoring_seconds; });
  per_session_split("ar3l_promotion_decisions_total",
                    "Snapshots the promotion gate checked on the audit set, by decision.",
                    "decision", "promoted", "refused", [](const SessionCounters& c) {
                      return std::make_pair(double(c.snapshots_promoted),
                                            double(c.snapshots_refused));
                    });
  per_session(MetricType::kCounter, "ar3l_labels_human_total",
              "Labels a person gave in the web inspector, overrules included.",
              [](const Session& s) { return double(s.counters().labels_human); });
  per_session(MetricType::kCounter, "ar3l_labels_overruled_total",
              "Loaded labels whose value a human overrule replaced in training.",
              [](const Session& s) { return double(s.counters().labels_overruled); });
}

void ServiceMetrics::CountCall(const char* rpc, const char* code,
                               std::chrono::steady_clock::time_point start) {
  if (requests_) requests_->WithLabels({rpc, code}).Increment();
  ObserveLatency(rpc, start);
}

void ServiceMetrics::ObserveLatency(const char* what, std::chrono::steady_clock::time_point start) {
  if (latency_) latency_->WithLabels({what}).Observe(Seconds(start));
}

void ServiceMetrics::CountFrames(uint64_t rewarded, uint64_t rejected) {
  if (frames_) frames_->Increment(double(rewarded));
  if (frame_errors_) frame_errors_->Increment(double(rejected));
}

void ServiceMetrics::CountRelabelFrames(uint64_t rewarded) {
  if (relabel_frames_) relabel_frames_->Increment(double(rewarded));
}

void ServiceMetrics::CountLabel(const std::string& outcome) {
  if (labels_) labels_->WithLabels({outcome}).Increment();
}

}  // namespace ar3l::reward::server

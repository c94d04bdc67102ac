#include "services/labeler/offline/eval_report.h"

#include <cstdio>
#include <nlohmann/json.hpp>
#include <unordered_map>

#include "services/labeler/offline/batch_job.h"

namespace ar3l::labeler {
namespace {

using json = nlohmann::ordered_json;
using storage::BatchItemStatus;
using storage::BatchLabelRow;

std::optional<double> Ratio(uint64_t numerator, uint64_t denominator) {
  if (denominator == 0) return std::nullopt;
  return static_cast<double>(numerator) / static_cast<double>(denominator);
}

json Number(const std::optional<double>& value) { return value ? json(*value) : json(nullptr); }

// Model turns answered for a row: the length of its stored raw answers (a JSON array).
uint64_t ModelTurns(const std::string& raw_answers) {
  const json turns = json::parse(raw_answers, nullptr, false);
  return turns.is_array() ? turns.size() : 0;
}

json StatsJson(const AccuracyStats& s) {
  return json{{"n", s.n},
              {"correct", s.correct},
              {"accuracy", Number(s.accuracy())},
              {"n_label_1", s.n_label_1},
              {"label_1_accuracy", Number(s.label_1_accuracy())},
              {"n_label_0", s.n_label_0},
              {"label_0_accuracy", Number(s.label_0_accuracy())},
              {"confusion", {{"tp", s.tp}, {"fp", s.fp}, {"tn", s.tn}, {"fn", s.fn}}},
              {"answers",
               {{"second_better", s.answered_second},
                {"first_better", s.answered_first},
                {"equal", s.answered_equal}}},
              {"labelled", s.labelled},
              {"invalid", s.invalid},
              {"invalid_rate", Number(Ratio(s.invalid, s.n))},
              {"failed", s.failed},
              {"failed_rate", Number(Ratio(s.failed, s.n))},
              {"inconsistent", s.inconsistent},
              {"accepted_accuracy", Number(s.accepted_accuracy())},
              {"acceptance_rate", Number(s.acceptance_rate())},
              {"vlm_requests", s.vlm_requests},
              {"requests_per_accepted_label", Number(s.requests_per_accepted_label())},
              {"cached", s.cached},
              {"latency_ms_total", s.latency_ms_total},
              {"latency_ms_mean", Number(Ratio(s.latency_ms_total, s.timed))},
              {"input_tokens", s.input_tokens},
              {"output_tokens", s.output_tokens}};
}

std::string Fixed(const std::optional<double>& value, const char* format) {
  if (!value) return "-";
  char text[32];
  std::snprintf(text, sizeof(text), format, *value);
  return text;
}

// Pipes would end a Markdown table cell.
std::string Cell(const std::string& text) {
  std::string out;
  for (char c : text) out += c == '|' ? std::string("\\|") : std::string(1, c);
  return out;
}

std::string MarkdownRow(const std::string& name, const AccuracyStats& s) {
  return "| " + Cell(name) + " | " + std::to_string(s.n) + " | " + Fixed(s.accuracy(), "%.3f") +
         " | " + Fixed(s.label_1_accuracy(), "%.3f") + " | " + Fixed(s.label_0_accuracy(), "%.3f") +
         " | " + std::to_string(s.tp) + " | " + std::to_string(s.fp) + " | " +
         std::to_string(s.tn) + " | " + std::to_string(s.fn) + " | " + std::to_string(s.invalid) +
         " | " + std::to_string(s.failed) + " | " + std::to_string(s.inconsistent) + " | " +
         Fixed(s.acceptance_rate(), "%.3f") + " | " + Fixed(s.accepted_accuracy(), "%.3f") + " | " +
         Fixed(s.requests_per_accepted_label(), "%.2f") + " | " +
         Fixed(Ratio(s.latency_ms_total, s.timed), "%.0f") + " | " +
         std::to_string(s.input_tokens) + " | " + std::to_string(s.output_tokens) + " |\n";
}

}  // namespace

void AccuracyStats::Add(const BatchLabelRow& row, int truth) {
  ++n;
  const int expected = PredictedClass(truth);
  (expected == 1 ? n_label_1 : n_label_0) += 1;
  input_tokens += static_cast<uint64_t>(row.input_tokens);
  output_tokens += static_cast<uint64_t>(row.output_tokens);
  if (row.cached) ++cached;
  vlm_requests += ModelTurns(row.raw_answers);
  if (row.status == BatchItemStatus::kFailed) {
    ++failed;
    return;
  }
  if (!row.cached) {
    latency_ms_total += static_cast<uint64_t>(row.latency_ms);
    ++timed;
  }
  if (row.status == BatchItemStatus::kInvalid || !row.label) {
    ++invalid;
    if (IsInconsistentRow(row)) ++inconsistent;
    return;
  }
  ++labelled;
  (*row.label == 1 ? answered_second : *row.label == 0 ? answered_first : answered_equal) += 1;
  const int predicted = PredictedClass(*row.label);
  if (predicted == expected) {
    ++correct;
    (expected == 1 ? correct_label_1 : correct_label_0) += 1;
  }
  if (predicted == 1) {
    (expected == 1 ? tp : fp) += 1;
  } else {
    (expected == 0 ? tn : fn) += 1;
  }
}

std::optional<double> AccuracyStats::accuracy() const { return Ratio(correct, n); }
std::optional<double> AccuracyStats::label_1_accuracy() const {
  return Ratio(correct_label_1, n_label_1);
}
std::optional<double> AccuracyStats::label_0_accuracy() const {
  return Ratio(correct_label_0, n_label_0);
}
std::optional<double> AccuracyStats::accepted_accuracy() const { return Ratio(correct, labelled); }
std::optional<double> AccuracyStats::acceptance_rate() const { return Ratio(labelled, n); }
std::optional<double> AccuracyStats::requests_per_accepted_label() const {
  return Ratio(vlm_requests, labelled);
}

EvalReport BuildEvalReport(const std::vector<BatchItem>& items,
                           const std::vector<BatchLabelRow>& rows) {
  std::unordered_map<std::string, const BatchLabelRow*> by_key;
  for (const BatchLabelRow& row : rows) by_key[row.item_key] = &row;
  EvalReport report;
  report.items = items.size();
  for (const BatchItem& item : items) {
    auto it = by_key.find(item.key);
    if (it == by_key.end()) {
      ++report.not_run;
      continue;
    }
    if (!item.truth) continue;  // nothing to score against
    AccuracyStats& task = report.tasks[item.task];
    task.Add(*it->second, *item.truth);
    report.overall.Add(*it->second, *item.truth);
  }
  return report;
}

std::string EvalReportJson(const EvalReport& report, const EvalContext& context) {
  json tasks = json::object();
  double accuracy_sum = 0;
  int scored_tasks = 0;
  for (const auto& [name, stats] : report.tasks) {
    tasks[name] = StatsJson(stats);
    if (stats.accuracy()) {
      accuracy_sum += *stats.accuracy();
      ++scored_tasks;
    }
  }
  json overall = StatsJson(report.overall);
  overall["mean_task_accuracy"] =
      Number(scored_tasks > 0 ? std::optional<double>(accuracy_sum / scored_tasks) : std::nullopt);
  const json result = {
      {"protocol", "VLM-AR3L label accuracy (Table 1)"},
      {"prediction",
       "label 1 (Image 2 better) -> 1; label 0 or -1 -> 0 (S1: y_hat = max(y - 1, 0))"},
      {"invalid_counts_as_wrong", true},
      {"failed_counts_as_wrong", true},
      {"job", context.job},
      {"dataset", context.dataset},
      {"backend", context.backend},
      {"model", context.model},
      {"prompt_style", context.prompt_style},
      {"double_check", context.double_check},
      {"items", report.items},
      {"not_run", report.not_run},
      {"complete", report.not_run == 0 && context.stop_reason.empty()},
      {"stop_reason", context.stop_reason.empty() ? json(nullptr) : json(context.stop_reason)},
      {"wall_time_s", context.wall_time_s},
      {"finished_this_run", context.finished_this_run},
      {"pairs_per_s",
       Number(context.wall_time_s > 0
                  ? std::optional<double>(context.finished_this_run / context.wall_time_s)
                  : std::nullopt)},
      {"overall", overall},
      {"tasks", tasks},
  };
  return result.dump(2, ' ', false, json::error_handler_t::replace) + "\n";
}

std::string EvalReportMarkdown(const EvalReport& report, const EvalContext& context) {
  std::string text = "# Label accuracy: " + Cell(context.backend) +
                     (context.model.empty() ? "" : " " + Cell(context.model)) + ", prompt " +
                     Cell(context.prompt_style) +
                     (context.double_check ? ", double check (both orders)" : "") + "\n\n";
  text += "Dataset `" + context.dataset + "`, job `" + context.job + "`. Predicted class: label " +
          "1 -> 1, label 0 or -1 -> 0. Invalid answers and failed queries count as wrong in "
          "`accuracy`; `accepted acc` is over the labelled items only, `accepted` their share, "
          "`requests/label` model turns answered per accepted label.\n";
  if (report.not_run > 0 || !context.stop_reason.empty()) {
    text += "\n**Incomplete:** " + std::to_string(report.not_run) + " of " +
            std::to_string(report.items) + " items not run" +
            (context.stop_reason.empty() ? "" : " (" + Cell(context.stop_reason) + ")") + ".\n";
  }
  text +=
      "\n| task | n | accuracy | label-1 acc | label-0 acc | tp | fp | tn | fn | invalid | "
      "failed | inconsistent | accepted | accepted acc | requests/label | mean latency ms | "
      "input tokens | output tokens |\n"
      "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
      "\n";
  for (const auto& [name, stats] : report.tasks) text += MarkdownRow(name, stats);
  text += MarkdownRow("overall", report.overall);
  return text;
}

}  // namespace ar3l::labeler

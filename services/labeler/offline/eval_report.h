// The paper's label-accuracy protocol (Table 1) over a job's stored results: per task and
// overall accuracy, per-label accuracy, confusion counts, invalid and failed rates, latency
// and tokens; rendered as the results JSON and a Markdown table.
//
// Protocol: the predicted class is 1 for label 1 (Image 2 better) and 0 for label 0 or -1
// (the paper's y_hat = max(y - 1, 0) on S1 answers 0/1/2); the truth is the dataset label. An
// invalid answer (unparseable, safety block) or a failed query has no prediction and counts as
// wrong; both are also counted on their own. The confusion counts (positive = class 1) cover
// answered items only.
//
// For the double check (and any run that leaves items unlabelled) the report also gives the
// accuracy of the accepted labels alone (correct / labelled), the acceptance rate (labelled /
// n) and the requests per accepted label: model turns answered (one HTTP request each, retries
// not counted; a cached answer counts what it cost when it was asked, so a rerun reports the
// same figure) over labelled items.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "services/labeler/offline/pair_dataset.h"
#include "storage/batch_labels.h"

namespace ar3l::labeler {

struct AccuracyStats {
  uint64_t n = 0;  // evaluated items: labelled + invalid + failed
  uint64_t correct = 0;
  uint64_t n_label_1 = 0;
  uint64_t correct_label_1 = 0;
  uint64_t n_label_0 = 0;
  uint64_t correct_label_0 = 0;
  uint64_t tp = 0, fp = 0, tn = 0, fn = 0;
  uint64_t answered_second = 0;  // label 1
  uint64_t answered_first = 0;   // label 0
  uint64_t answered_equal = 0;   // label -1
  uint64_t labelled = 0;
  uint64_t invalid = 0;
  uint64_t inconsistent = 0;  // of `invalid`: the double check's orders disagreed
  uint64_t failed = 0;
  uint64_t vlm_requests = 0;  // model turns answered, both orders of a double check
  uint64_t cached = 0;
  uint64_t latency_ms_total = 0;
  uint64_t timed = 0;  // answered, not from the cache: what latency_ms_total covers
  uint64_t input_tokens = 0;
  uint64_t output_tokens = 0;

  // Adds a row whose truth is known.
  void Add(const storage::BatchLabelRow& row, int truth);
  std::optional<double> accuracy() const;
  std::optional<double> label_1_accuracy() const;
  std::optional<double> label_0_accuracy() const;
  std::optional<double> accepted_accuracy() const;  // correct / labelled
  std::optional<double> acceptance_rate() const;    // labelled / n
  std::optional<double> requests_per_accepted_label() const;
};

struct EvalReport {
  std::map<std::string, AccuracyStats> tasks;
  AccuracyStats overall;
  uint64_t items = 0;    // items of this evaluation
  uint64_t not_run = 0;  // items without a stored result (the run stopped early)
};

// Over the rows of `items` only (a job may hold more, e.g. from a wider earlier run).
EvalReport BuildEvalReport(const std::vector<BatchItem>& items,
                           const std::vector<storage::BatchLabelRow>& rows);

struct EvalContext {
  std::string job;
  std::string dataset;
  std::string backend;
  std::string model;
  std::string prompt_style;
  bool double_check = false;
  std::string stop_reason;  // empty when the run finished
  double wall_time_s = 0;   // of this run
  uint64_t finished_this_run = 0;
};

// The results JSON, pretty-printed:
//   {"protocol", "prediction", "invalid_counts_as_wrong": true, "failed_counts_as_wrong": true,
//    "job", "dataset", "backend", "model", "prompt_style", "double_check",
//    "items", "not_run", "complete", "stop_reason" (null when finished),
//    "wall_time_s", "finished_this_run", "pairs_per_s" (this run),
//    "overall": {STATS, "mean_task_accuracy"}, "tasks": {"<task>": {STATS}, ...}}
// STATS: n (labelled + invalid + failed), correct, accuracy, n_label_1, label_1_accuracy,
// n_label_0, label_0_accuracy, confusion {tp, fp, tn, fn} (answered items; positive = class
// 1), answers {second_better, first_better, equal}, labelled, invalid, invalid_rate, failed,
// failed_rate, inconsistent, accepted_accuracy, acceptance_rate, vlm_requests,
// requests_per_accepted_label, cached, latency_ms_total, latency_ms_mean (answered items not from
// the cache), input_tokens, output_tokens. Ratios with a zero denominator are null.
std::string EvalReportJson(const EvalReport& report, const EvalContext& context);
// One row per task plus the overall row.
std::string EvalReportMarkdown(const EvalReport& report, const EvalContext& context);

}  // namespace ar3l::labeler

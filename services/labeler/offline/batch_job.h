// The machinery `batch` and `eval` share: label a list of items with N LabelPair calls in
// flight and commit each result to the labeler database (table batch_labels) as it finishes,
// so that a rerun of the same job skips what is done (labelled or invalid) and retries what
// failed, and a killed run loses at most its in-flight items.
#pragma once

#include <chrono>
#include <cstdint>
#include <string>
#include <vector>

#include "common/status.h"
#include "services/labeler/core/labeler.h"
#include "services/labeler/offline/pair_dataset.h"
#include "storage/batch_labels.h"

namespace ar3l::storage {
class Database;
}

namespace ar3l::labeler {

struct JobOptions {
  std::string job;              // the batch_labels job name
  std::string title = "batch";  // progress line prefix
  int in_flight = 8;
  bool terminal = false;  // redraw a progress line (else print one every progress_interval)
  std::chrono::seconds progress_interval{30};
  int max_failures_shown = 10;  // failed items printed individually, then only counted
};

struct JobSummary {
  uint64_t items = 0;         // in the item list
  uint64_t already_done = 0;  // labelled or invalid by an earlier run: skipped
  uint64_t retried = 0;       // failed in an earlier run: asked again
  uint64_t stale = 0;  // done with other settings (model parameters, images, goal): asked again
  // This run's results.
  uint64_t labelled = 0;
  uint64_t invalid = 0;
  uint64_t failed = 0;
  uint64_t inconsistent = 0;  // of `invalid`: the double check's two orders disagreed
  uint64_t cached = 0;
  uint64_t input_tokens = 0;
  uint64_t output_tokens = 0;
  uint64_t not_run = 0;  // left for a later run because this one stopped
  double seconds = 0;
  // Set when the run stopped early: the budget, a paused backend (bad key, unknown model,
  // billing), the provider's quota, or SIGINT/SIGTERM.
  std::string stop_reason;
  bool interrupted = false;

  uint64_t finished() const { return labelled + invalid + failed; }
};

// Labels the items not done yet under `options.job` (the first configured backend answers).
// An item done with other answer settings (model parameters, image preparation, goal) counts
// as not done: the job's results always match the current settings.
// Items must have unique keys. Errors only for a database that cannot be read or written
// (the run stops; what was committed stays). SIGINT/SIGTERM cancel the in-flight calls and
// stop the run (a second signal kills the process).
StatusOr<JobSummary> RunLabelJob(const std::vector<BatchItem>& items, Labeler& labeler,
                                 storage::Database& db, const ImageLoader& loader,
                                 const JobOptions& options);

// One line for the end of a run, e.g. `eval "job": 800 items: 798 labelled, 2 invalid, 0
// failed (0 cached) this run; 0 already done; 0 not run; 4.1 s, 195.1 pairs/s; tokens 420000
// in, 800 out`.
std::string SummaryLine(const std::string& title, const std::string& job,
                        const JobSummary& summary);

// The row stored for an item (exposed for tests): `result` when the call succeeded, else the
// failure `error` with the backend's identity from `backend`.
storage::BatchLabelRow MakeRow(const std::string& job, size_t ordinal, const BatchItem& item,
                               const BackendConfig& backend, const StatusOr<PairResult>& result);

// How an item whose double check disagreed is stored: status invalid, the error (the
// labeler's invalid reason) starting with this.
inline constexpr char kInconsistentPrefix[] = "inconsistent:";
bool IsInconsistentRow(const storage::BatchLabelRow& row);

// The labels' prediction for accuracy (the paper's y_hat = max(y - 1, 0) for S1 answers):
// label 1 (Image 2 better) predicts 1; label 0 and -1 (equal/unsure) predict 0.
inline int PredictedClass(int label) { return label == 1 ? 1 : 0; }

}  // namespace ar3l::labeler

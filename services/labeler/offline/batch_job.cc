#include "services/labeler/offline/batch_job.h"

#include <signal.h>

#include <atomic>
#include <cstdio>
#include <iomanip>
#include <nlohmann/json.hpp>
#include <sstream>
#include <thread>

#include "common/codec.h"
#include "common/mutex.h"
#include "services/labeler/offline/label_pool.h"
#include "services/labeler/offline/progress.h"
#include "storage/database.h"

namespace ar3l::labeler {
namespace {

using storage::BatchItemStatus;
using storage::BatchLabelRow;

int64_t NowUnixMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

// Set by the signal handler; only a lock-free atomic store happens there.
std::atomic<bool> g_interrupted{false};

void OnInterrupt(int) { g_interrupted.store(true); }

// Catches SIGINT and SIGTERM for the duration of a run. SA_RESETHAND restores the default
// action after the first signal, so a second one kills the process as usual.
class InterruptGuard {
 public:
  InterruptGuard() {
    g_interrupted.store(false);
    struct sigaction action = {};
    action.sa_handler = OnInterrupt;
    sigemptyset(&action.sa_mask);
    action.sa_flags = SA_RESETHAND;
    sigaction(SIGINT, &action, &old_int_);
    sigaction(SIGTERM, &action, &old_term_);
  }
  ~InterruptGuard() {
    sigaction(SIGINT, &old_int_, nullptr);
    sigaction(SIGTERM, &old_term_, nullptr);
  }
  InterruptGuard(const InterruptGuard&) = delete;
  InterruptGuard& operator=(const InterruptGuard&) = delete;

  static bool interrupted() { return g_interrupted.load(); }

 private:
  struct sigaction old_int_ = {};
  struct sigaction old_term_ = {};
};

std::string EncodeRawAnswers(const std::vector<std::string>& answers) {
  // Replace, not throw, on invalid UTF-8: a model's text is not guaranteed to be valid.
  return nlohmann::json(answers).dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

// Everything besides the images and the goal that changes an answer: the backend's model,
// prompt and request parameters, and how images are prepared. Not the endpoint or the key.
std::string AnswerSettings(const Labeler& labeler) {
  const BackendConfig& backend = labeler.backends().front()->config();
  const LabelerOptions& options = labeler.options();
  nlohmann::json settings = {{"backend", backend.kind},
                             {"model", backend.model},
                             {"prompt", PromptStyleName(backend.prompt_style)},
                             {"max_output_tokens", backend.max_output_tokens},
                             {"temperature", backend.temperature},
                             {"system_prompt", backend.system_prompt},
                             {"image_detail", backend.image_detail},
                             {"max_image_side", options.max_image_side},
                             {"reencode_as", ImageEncodingName(options.reencode_as)},
                             {"jpeg_quality", options.jpeg_quality}};
  // Only when on, so that results stored before the flag existed stay valid.
  if (options.double_check) settings["double_check"] = true;
  if (backend.kind == "scripted") {
    const ScriptedTeacherOptions& scripted = backend.scripted;
    settings["scripted"] = {{"beta", scripted.beta},
                            {"mistake", scripted.mistake},
                            {"equal_margin", scripted.equal_margin},
                            {"skip_below", scripted.skip_below.value_or(-1e300)},
                            {"cyclic_period", scripted.cyclic_period},
                            {"seed", scripted.seed}};
  }
  return settings.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

// A short fingerprint of the answer settings plus the item's goal.
std::string Fingerprint(const std::string& settings, const std::string& goal) {
  return Sha256Hex(settings + "\n" + goal).substr(0, 16);
}

// Why a failed call means the run cannot go on (empty: only this item failed).
std::string StopReasonOf(const Status& status) {
  if (status.code() == StatusCode::kResourceExhausted) return status.message();
  if (status.code() == StatusCode::kFailedPrecondition) return status.message();
  if (status.code() == StatusCode::kCancelled) return "interrupted";
  return "";
}

// An item's result that is not stored: nothing was asked (the budget refused the query) or
// the call was abandoned (shutdown), so a later run asks again.
bool IsNotAnAttempt(const Status& status, const Labeler& labeler) {
  if (status.code() == StatusCode::kCancelled) return true;
  return status.code() == StatusCode::kResourceExhausted && labeler.budget().exhausted() &&
         status.message().rfind("budget exhausted", 0) == 0;
}

// The counters and stop state the worker threads share.
class RunState {
 public:
  void Record(const BatchLabelRow& row) {
    MutexLock lock(&mutex_);
    switch (row.status) {
      case BatchItemStatus::kLabelled: ++summary_.labelled; break;
      case BatchItemStatus::kInvalid: ++summary_.invalid; break;
      case BatchItemStatus::kFailed: ++summary_.failed; break;
    }
    if (IsInconsistentRow(row)) ++summary_.inconsistent;
    if (row.cached) ++summary_.cached;
    summary_.input_tokens += static_cast<uint64_t>(row.input_tokens);
    summary_.output_tokens += static_cast<uint64_t>(row.output_tokens);
  }
  void Stop(const std::string& reason) {
    MutexLock lock(&mutex_);
    if (summary_.stop_reason.empty()) summary_.stop_reason = reason;
    stopped_.store(true);
  }
  void Fail(const Status& status) {
    MutexLock lock(&mutex_);
    if (storage_error_.ok()) storage_error_ = status;
    stopped_.store(true);
  }
  bool stopped() const { return stopped_.load(); }
  Status storage_error() const {
    MutexLock lock(&mutex_);
    return storage_error_;
  }
  JobSummary summary() const {
    MutexLock lock(&mutex_);
    return summary_;
  }

 private:
  mutable Mutex mutex_;
  JobSummary summary_ AR3L_GUARDED_BY(mutex_);
  Status storage_error_ AR3L_GUARDED_BY(mutex_);
  std::atomic<bool> stopped_{false};
};

// Redraws the progress line and turns a caught signal into cancellation of the in-flight
// calls (WakeAll cannot run inside a signal handler).
class Ticker {
 public:
  Ticker(Progress& progress, Labeler& labeler, std::atomic<bool>& cancel, bool terminal)
      : thread_([this, &progress, &labeler, &cancel, terminal] {
          const auto period = std::chrono::milliseconds(terminal ? 200 : 500);
          MutexLock lock(&mutex_);
          while (!done_) {
            if (InterruptGuard::interrupted() && !cancel.load()) {
              cancel.store(true);
              labeler.WakeAll();
            }
            progress.Tick();
            wake_.WaitFor(&mutex_, period, [this] {
              mutex_.AssertHeld();
              return done_;
            });
          }
        }) {}
  ~Ticker() {
    {
      MutexLock lock(&mutex_);
      done_ = true;
    }
    wake_.SignalAll();
    thread_.join();
  }

 private:
  Mutex mutex_;
  CondVar wake_;
  bool done_ AR3L_GUARDED_BY(mutex_) = false;
  std::thread thread_;  // last: starts after the members it uses
};

}  // namespace

BatchLabelRow MakeRow(const std::string& job, size_t ordinal, const BatchItem& item,
                      const BackendConfig& backend, const StatusOr<PairResult>& result) {
  BatchLabelRow row;
  row.job = job;
  row.item_key = item.key;
  row.ordinal = static_cast<int64_t>(ordinal);
  row.task = item.task;
  row.first_ref = item.first_ref;
  row.second_ref = item.second_ref;
  row.truth = item.truth;
  row.backend = backend.kind;
  row.model = backend.model;
  row.prompt_style = PromptStyleName(backend.prompt_style);
  row.raw_answers = "[]";
  if (!result.ok()) {
    row.status = BatchItemStatus::kFailed;
    row.error = result.status().ToString();
    return row;
  }
  row.status = result->label ? BatchItemStatus::kLabelled : BatchItemStatus::kInvalid;
  row.label = result->label;
  row.error = result->label ? "" : result->invalid_reason;
  row.raw_answers = EncodeRawAnswers(result->raw_answers);
  row.backend = result->source_backend;
  row.model = result->model;
  row.prompt_style = result->prompt_style;
  row.latency_ms = result->latency_ms;
  row.input_tokens = result->input_tokens;
  row.output_tokens = result->output_tokens;
  row.attempts = result->attempts;
  row.cached = result->cached;
  return row;
}

namespace {

// Asks about one item. nullopt: nothing to store (see IsNotAnAttempt); `stop` says why the
// run must end, if it must.
std::optional<BatchLabelRow> LabelItem(const BatchItem& item, size_t ordinal, Labeler& labeler,
                                       const ImageLoader& loader, const std::string& job,
                                       const std::atomic<bool>& cancel, std::string& stop) {
  const BackendConfig& backend = labeler.backends().front()->config();
  StatusOr<LoadedImage> first = loader.Load(item.first_ref);
  StatusOr<LoadedImage> second = first.ok() ? loader.Load(item.second_ref) : first.status();
  if (!second.ok()) return MakeRow(job, ordinal, item, backend, second.status());
  PairRequest request;
  request.goal = item.goal;
  request.first = first->view();
  request.second = second->view();
  request.ground_truth_first = item.ground_truth_first;
  request.ground_truth_second = item.ground_truth_second;
  request.cancel = &cancel;
  StatusOr<PairResult> result = labeler.LabelPair(request);
  if (!result.ok()) {
    stop = StopReasonOf(result.status());
    if (IsNotAnAttempt(result.status(), labeler)) return std::nullopt;
  }
  return MakeRow(job, ordinal, item, backend, result);
}

}  // namespace

StatusOr<JobSummary> RunLabelJob(const std::vector<BatchItem>& items, Labeler& labeler,
                                 storage::Database& db, const ImageLoader& loader,
                                 const JobOptions& options) {
  StatusOr<std::unordered_map<std::string, storage::BatchItemState>> states =
      db.batch_labels().States(options.job);
  if (!states.ok()) return states.status();
  const std::string settings = AnswerSettings(labeler);
  JobSummary before;
  before.items = items.size();
  std::vector<size_t> pending;
  std::vector<std::string> fingerprints(items.size());
  for (size_t i = 0; i < items.size(); ++i) {
    fingerprints[i] = Fingerprint(settings, items[i].goal);
    auto it = states->find(items[i].key);
    if (it == states->end()) {
      pending.push_back(i);
    } else if (it->second.status == BatchItemStatus::kFailed) {
      ++before.retried;
      pending.push_back(i);
    } else if (it->second.settings != fingerprints[i]) {
      ++before.stale;
      pending.push_back(i);
    } else {
      ++before.already_done;
    }
  }
  if (before.stale > 0) {
    std::fprintf(stderr,
                 "%s: %llu stored results of job \"%s\" were made with other settings (model "
                 "parameters, image size or goal): asking again\n",
                 options.title.c_str(), static_cast<unsigned long long>(before.stale),
                 options.job.c_str());
  }

  InterruptGuard interrupt_guard;
  std::atomic<bool> cancel{false};
  RunState state;
  std::atomic<int> failures_shown{0};
  Progress progress(options.title, pending.size(), options.terminal, options.progress_interval);
  {
    Ticker ticker(progress, labeler, cancel, options.terminal);
    RunInParallel(pending.size(), options.in_flight, [&](size_t i) {
      if (state.stopped() || cancel.load()) return false;
      const size_t index = pending[i];
      std::string stop;
      std::optional<BatchLabelRow> row =
          LabelItem(items[index], index, labeler, loader, options.job, cancel, stop);
      if (row) {
        row->settings = fingerprints[index];
        Status stored = db.batch_labels().Put(*row, NowUnixMs());
        if (!stored.ok()) {
          state.Fail(stored);
          return false;
        }
        state.Record(*row);
        const bool failed = row->status == BatchItemStatus::kFailed;
        progress.Count(failed, row->status == BatchItemStatus::kInvalid);
        if (failed && failures_shown.fetch_add(1) < options.max_failures_shown) {
          progress.Note(options.title + ": " + row->item_key + " failed: " + row->error);
        }
      }
      if (!stop.empty()) {
        state.Stop(stop);
        return false;
      }
      return true;
    });
  }
  progress.Finish();
  AR3L_RETURN_IF_ERROR(state.storage_error());

  JobSummary summary = state.summary();
  summary.items = before.items;
  summary.already_done = before.already_done;
  summary.retried = before.retried;
  summary.stale = before.stale;
  summary.not_run = pending.size() - summary.finished();
  summary.seconds = progress.seconds();
  summary.interrupted = InterruptGuard::interrupted();
  if (summary.interrupted) summary.stop_reason = "interrupted";
  if (summary.failed > static_cast<uint64_t>(options.max_failures_shown)) {
    progress.Note(options.title + ": " +
                  std::to_string(summary.failed - options.max_failures_shown) +
                  " more failed items not shown");
  }
  return summary;
}

bool IsInconsistentRow(const BatchLabelRow& row) {
  return row.status == BatchItemStatus::kInvalid && row.error.rfind(kInconsistentPrefix, 0) == 0;
}

std::string SummaryLine(const std::string& title, const std::string& job,
                        const JobSummary& summary) {
  const double rate = summary.seconds > 0 ? summary.finished() / summary.seconds : 0;
  std::ostringstream line;
  line << title << " \"" << job << "\": " << summary.items << " items: " << summary.labelled
       << " labelled, " << summary.invalid << " invalid, " << summary.failed << " failed ("
       << summary.cached << " cached";
  if (summary.inconsistent > 0)
    line << "; " << summary.inconsistent << " of the invalid inconsistent";
  line << ") this run; " << summary.already_done << " already done; ";
  if (summary.stale > 0) line << summary.stale << " asked again (settings changed); ";
  line << summary.not_run << " not run; " << std::fixed << std::setprecision(1) << summary.seconds
       << " s, " << rate << " pairs/s; tokens " << summary.input_tokens << " in, "
       << summary.output_tokens << " out";
  return line.str();
}

}  // namespace ar3l::labeler

// `ar3l-labeler eval`: the paper's label-accuracy protocol (Table 1) on a labelled pair
// folder. Labels through the same resumable, cached job machinery as `batch` (job
// "eval:<dataset>:<backend>:<model>:<prompt>"), then writes the results JSON and a Markdown
// table.
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "services/labeler/commands.h"
#include "services/labeler/core/cli_options.h"
#include "services/labeler/offline/batch_export.h"
#include "services/labeler/offline/batch_flags.h"
#include "services/labeler/offline/batch_job.h"
#include "services/labeler/offline/eval_report.h"
#include "services/labeler/offline/progress.h"
#include "storage/database.h"

namespace ar3l::labeler {
namespace {

constexpr char kCommand[] = "eval";

struct EvalFlags {
  SourceFlags source;
  RunFlags run;
  std::string out;
  std::string markdown;  // default: `out` with .md
};

std::string Help() {
  return "usage: ar3l-labeler eval --dataset DIR --out results.json [flags]\n"
         "The label-accuracy protocol of the paper (Table 1) on a labelled pair folder: per task\n"
         "and overall accuracy, label-1 and label-0 accuracy, confusion counts (positive = Image "
         "2\n"
         "better), invalid (unparseable) and failed counts, latency and tokens. Predicted class:\n"
         "label 1 -> 1, label 0 or -1 -> 0 (S1: y_hat = max(y - 1, 0)); an invalid answer or a\n"
         "failed query counts as wrong. Results are stored like `batch` results, so a rerun\n"
         "resumes and repeated questions come from the response cache.\n\n" +
         SourceFlagsHelp(false) +
         RunFlagsHelp("eval:<dataset path>:<backend>:<model>:<prompt>[:double-check]") +
         R"(Report:
  --out FILE                results JSON (required): overall.accuracy, tasks.<task>.accuracy, ...
  --markdown FILE           Markdown table (default: --out with the extension .md)
  --help                    this text
Exit codes: 0 every item answered (labelled or invalid); 1 a runtime failure, a run stopped
early (budget, paused backend, quota, signal; the report then says "complete": false) or
items left failed; 2 bad usage.

)" + CommonOptionsHelp();
}

std::string MarkdownPathFor(const std::string& out) {
  const size_t slash = out.find_last_of('/');
  const size_t dot = out.find_last_of('.');
  if (dot != std::string::npos && (slash == std::string::npos || dot > slash)) {
    return out.substr(0, dot) + ".md";
  }
  return out + ".md";
}

void AddEvalFlags(FlagSet* set, EvalFlags* eval) {
  AddSourceFlags(set, false, &eval->source);
  AddRunFlags(set, &eval->run);
  set->Add("out", TextFlag(&eval->out));
  set->Add("markdown", TextFlag(&eval->markdown));
}

Status Finish(EvalFlags& eval) {
  if (eval.source.dataset.empty()) return InvalidArgumentError("--dataset DIR is required");
  if (eval.out.empty()) return InvalidArgumentError("--out FILE is required");
  if (eval.markdown.empty()) eval.markdown = MarkdownPathFor(eval.out);
  return Status::Ok();
}

// Labels what is not done yet; the summary, or the status for the caller to report.
StatusOr<JobSummary> Label(const EvalFlags& eval, const CommonOptions& common,
                           const std::string& job, const std::vector<BatchItem>& items,
                           storage::Database& db) {
  StatusOr<std::unique_ptr<Labeler>> labeler =
      Labeler::Create(common.labeler, common.backends, &db);
  if (!labeler.ok()) return labeler.status();
  const JobOptions options = JobOptionsFor(kCommand, job, eval.run);
  const ImageLoader loader(nullptr);
  return RunLabelJob(items, **labeler, db, loader, options);
}

// Writes the JSON and the Markdown report; prints the table on stdout.
Status Report(const EvalFlags& eval, const CommonOptions& common, const std::string& job,
              const std::vector<BatchItem>& items, const JobSummary& summary,
              storage::Database& db) {
  StatusOr<std::vector<storage::BatchLabelRow>> rows = db.batch_labels().List(job);
  if (!rows.ok()) return rows.status();
  const EvalReport report = BuildEvalReport(items, *rows);
  const BackendConfig& backend = common.backends.front();
  EvalContext context;
  context.job = job;
  context.dataset = eval.source.dataset;
  context.backend = backend.kind;
  context.model = backend.model;
  context.prompt_style = PromptStyleName(backend.prompt_style);
  context.double_check = common.labeler.double_check;
  context.stop_reason = summary.stop_reason;
  context.wall_time_s = summary.seconds;
  context.finished_this_run = summary.finished();
  const std::string markdown = EvalReportMarkdown(report, context);
  AR3L_RETURN_IF_ERROR(WriteFileAtomically(eval.out, EvalReportJson(report, context)));
  AR3L_RETURN_IF_ERROR(WriteFileAtomically(eval.markdown, markdown));
  std::fputs(markdown.c_str(), stdout);
  std::fflush(stdout);
  const AccuracyStats& all = report.overall;
  std::fprintf(
      stderr,
      "eval: accuracy %.4f over %llu items (invalid %llu, of them inconsistent %llu; failed "
      "%llu, not run %llu); accepted %.4f, accuracy of accepted labels %.4f, %.2f requests per "
      "accepted label; wrote %s and %s\n",
      all.accuracy().value_or(0.0), static_cast<unsigned long long>(all.n),
      static_cast<unsigned long long>(all.invalid),
      static_cast<unsigned long long>(all.inconsistent),
      static_cast<unsigned long long>(all.failed), static_cast<unsigned long long>(report.not_run),
      all.acceptance_rate().value_or(0.0), all.accepted_accuracy().value_or(0.0),
      all.requests_per_accepted_label().value_or(0.0), eval.out.c_str(), eval.markdown.c_str());
  return Status::Ok();
}

}  // namespace

int RunEval(const std::vector<std::string>& args) {
  CommonOptions common;
  EvalFlags eval;
  FlagSet set(LabelerWording());
  AddEvalFlags(&set, &eval);
  if (std::optional<int> done = ParseCommandStart(kCommand, args, Help(), &set, &common)) {
    return *done;
  }
  if (Status done = Finish(eval); !done.ok()) return UsageError(kCommand, done.message());

  StatusOr<std::vector<BatchItem>> items = LoadItems(eval.source, nullptr);
  if (!items.ok()) {
    return items.status().code() == StatusCode::kInvalidArgument
               ? UsageError(kCommand, items.status().message())
               : RuntimeError(kCommand, items.status().ToString());
  }
  StatusOr<std::unique_ptr<storage::Database>> db = OpenLabelerDatabase(common.db);
  if (!db.ok()) return RuntimeError(kCommand, db.status().ToString());
  const std::string job = eval.run.job.empty()
                              ? DefaultJobName(kCommand, eval.source, common.backends.front(),
                                               common.labeler.double_check)
                              : eval.run.job;

  StatusOr<JobSummary> summary = Label(eval, common, job, *items, **db);
  if (!summary.ok()) {
    return summary.status().code() == StatusCode::kInvalidArgument
               ? UsageError(kCommand, summary.status().message())
               : RuntimeError(kCommand, summary.status().ToString());
  }
  std::fprintf(stderr, "%s\n", SummaryLine(kCommand, job, *summary).c_str());
  if (!summary->stop_reason.empty()) {
    std::fprintf(stderr, "ar3l-labeler eval: stopped: %s; rerun to resume\n",
                 summary->stop_reason.c_str());
  }
  if (summary->interrupted) return 1;
  int code = summary->stop_reason.empty() && summary->failed == 0 && summary->not_run == 0 ? 0 : 1;
  if (Status reported = Report(eval, common, job, *items, *summary, **db); !reported.ok()) {
    code = RuntimeError(kCommand, "report: " + reported.ToString());
  }
  if (Status exported = ExportJob(**db, job, eval.run); !exported.ok()) {
    code = RuntimeError(kCommand, "export: " + exported.ToString());
  }
  return code;
}

}  // namespace ar3l::labeler

// `ar3l-labeler batch`: labels a pair folder or a reward session's stored frames offline into
// the labeler database, resumably; exports the results; pushes the labels to a reward session.
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

#include "services/labeler/commands.h"
#include "services/labeler/core/cli_options.h"
#include "services/labeler/offline/batch_flags.h"
#include "services/labeler/offline/batch_job.h"
#include "services/labeler/offline/batch_push.h"
#include "services/labeler/offline/progress.h"
#include "storage/database.h"

namespace ar3l::labeler {
namespace {

constexpr char kCommand[] = "batch";

struct BatchFlags {
  SourceFlags source;
  RunFlags run;
  std::string push_address;
  std::string push_session;  // default: source.session
  std::string auth_token_file;
  int64_t push_chunk = 64;
};

std::string Help() {
  return "usage: ar3l-labeler batch (--dataset DIR | --from-db REWARD.db --session ID) [flags]\n"
         "Labels image pairs offline into the labeler database (--db, table batch_labels), each\n"
         "result committed as it finishes: a killed or stopped run is resumed by running it\n"
         "again. Exports the job's results and pushes its labels to a reward session.\n"
         "Without --dataset and --from-db, only exports and pushes what --job already holds.\n\n" +
         SourceFlagsHelp(true) +
         RunFlagsHelp(
             "batch:<source>:<backend>:<model>:<prompt>, the source being the\n"
             "                            dataset path or db:<path>:<session>:seed<S>;\n"
             "                            :double-check appended with --double-check") +
         R"(Push (inline pairs with their images, IngestLabels; items a session accepted are not sent
to it again):
  --push ADDRESS            host:port of the reward server
  --push-session ID         the receiving session (default --session)
  --auth-token-file FILE    bearer token of the server (default $AR3L_AUTH_TOKEN)
  --push-chunk N            labels per call (default 64; at most 32 MiB of images per call)
  --help                    this text
Exit codes: 0 every item labelled (or answered without a label); 1 a runtime failure, a run
stopped early (budget, paused backend, quota, signal), items left failed, or rejected pushes;
2 bad usage.

)" + CommonOptionsHelp();
}

void AddBatchFlags(FlagSet* set, BatchFlags* batch) {
  AddSourceFlags(set, true, &batch->source);
  AddRunFlags(set, &batch->run);
  set->Add("push", TextFlag(&batch->push_address));
  set->Add("push-session", TextFlag(&batch->push_session));
  set->Add("auth-token-file", TextFlag(&batch->auth_token_file));
  set->Add("push-chunk",
           IntFlag("push-chunk", 1, 1000, [batch](int64_t v) { batch->push_chunk = v; }));
}

Status Validate(const BatchFlags& batch) {
  const SourceFlags& source = batch.source;
  if (!source.dataset.empty() && !source.from_db.empty()) {
    return InvalidArgumentError("give --dataset or --from-db, not both");
  }
  if (!source.from_db.empty() && source.session.empty()) {
    return InvalidArgumentError("--from-db needs --session ID");
  }
  if (!source.from_db.empty() && (!source.tasks.empty() || !source.goals_file.empty())) {
    return InvalidArgumentError("--tasks and --goals-file apply to --dataset only");
  }
  if (source.dataset.empty() && source.from_db.empty() && batch.run.job.empty()) {
    return InvalidArgumentError(
        "give --dataset DIR or --from-db PATH (or --job NAME to export "
        "or push stored results)");
  }
  if (!batch.push_address.empty() && batch.push_session.empty()) {
    return InvalidArgumentError("--push needs --push-session ID (or --session ID)");
  }
  return Status::Ok();
}

StatusOr<std::string> AuthToken(const BatchFlags& batch) {
  if (batch.auth_token_file.empty()) {
    const char* token = std::getenv("AR3L_AUTH_TOKEN");
    return std::string(token == nullptr ? "" : token);
  }
  std::ifstream in(batch.auth_token_file);
  std::string token;
  if (!in || !std::getline(in, token)) {
    return InvalidArgumentError("--auth-token-file: cannot read " + batch.auth_token_file);
  }
  while (!token.empty() && (token.back() == '\r' || token.back() == ' ')) token.pop_back();
  return token;
}

// Labels the items; the exit code so far (0, or 1 when something is left to do).
StatusOr<int> Label(const BatchFlags& batch, const CommonOptions& common, const std::string& job,
                    storage::Database& db, storage::Database* reward_db, bool* interrupted) {
  StatusOr<std::vector<BatchItem>> items = LoadItems(batch.source, reward_db);
  if (!items.ok()) return items.status();
  StatusOr<std::unique_ptr<Labeler>> labeler =
      Labeler::Create(common.labeler, common.backends, &db);
  if (!labeler.ok()) return labeler.status();
  const JobOptions options = JobOptionsFor(kCommand, job, batch.run);
  const ImageLoader loader(reward_db);
  StatusOr<JobSummary> summary = RunLabelJob(*items, **labeler, db, loader, options);
  if (!summary.ok()) return summary.status();
  std::fprintf(stderr, "%s\n", SummaryLine(kCommand, job, *summary).c_str());
  if (!summary->stop_reason.empty()) {
    std::fprintf(stderr, "ar3l-labeler batch: stopped: %s; rerun to resume\n",
                 summary->stop_reason.c_str());
  }
  *interrupted = summary->interrupted;
  const bool complete =
      summary->stop_reason.empty() && summary->failed == 0 && summary->not_run == 0;
  return complete ? 0 : 1;
}

// Pushes the job's labelled items; the exit code (0, or 1 on an error or rejections).
int Push(const BatchFlags& batch, const std::string& job, storage::Database& db,
         storage::Database* reward_db) {
  StatusOr<std::string> token = AuthToken(batch);
  if (!token.ok()) return RuntimeError(kCommand, token.status().message());
  PushOptions options;
  options.address = batch.push_address;
  options.session_id = batch.push_session;
  options.auth_token = *token;
  options.chunk_items = static_cast<size_t>(batch.push_chunk);
  const ImageLoader loader(reward_db);
  StatusOr<PushSummary> pushed = PushJob(db, job, loader, options);
  if (!pushed.ok()) return RuntimeError(kCommand, "push: " + pushed.status().ToString());
  std::fprintf(stderr,
               "batch push to %s: %llu labelled items, %llu already pushed, %llu accepted, %llu "
               "rejected\n",
               PushDestination(options).c_str(), static_cast<unsigned long long>(pushed->labelled),
               static_cast<unsigned long long>(pushed->already_pushed),
               static_cast<unsigned long long>(pushed->accepted),
               static_cast<unsigned long long>(pushed->rejected));
  for (const std::string& rejection : pushed->rejections) {
    std::fprintf(stderr, "  rejected %s\n", rejection.c_str());
  }
  return pushed->rejected == 0 ? 0 : 1;
}

}  // namespace

int RunBatch(const std::vector<std::string>& args) {
  CommonOptions common;
  BatchFlags batch;
  FlagSet set(LabelerWording());
  AddBatchFlags(&set, &batch);
  if (std::optional<int> done = ParseCommandStart(kCommand, args, Help(), &set, &common)) {
    return *done;
  }
  if (batch.push_session.empty()) batch.push_session = batch.source.session;
  if (Status valid = Validate(batch); !valid.ok()) return UsageError(kCommand, valid.message());

  StatusOr<std::unique_ptr<storage::Database>> db = OpenLabelerDatabase(common.db);
  if (!db.ok()) return RuntimeError(kCommand, db.status().ToString());
  std::unique_ptr<storage::Database> reward_db;
  if (!batch.source.from_db.empty()) {
    StatusOr<std::unique_ptr<storage::Database>> opened =
        storage::Database::Open(batch.source.from_db);
    if (!opened.ok()) return RuntimeError(kCommand, "--from-db: " + opened.status().ToString());
    reward_db = std::move(*opened);
  }
  const std::string job = batch.run.job.empty()
                              ? DefaultJobName(kCommand, batch.source, common.backends.front(),
                                               common.labeler.double_check)
                              : batch.run.job;

  int code = 0;
  if (!batch.source.dataset.empty() || reward_db != nullptr) {
    bool interrupted = false;
    StatusOr<int> labelled = Label(batch, common, job, **db, reward_db.get(), &interrupted);
    if (!labelled.ok()) {
      const Status& status = labelled.status();
      return status.code() == StatusCode::kInvalidArgument
                 ? UsageError(kCommand, status.message())
                 : RuntimeError(kCommand, status.ToString());
    }
    if (interrupted) return 1;  // the user asked to stop: no exports, no pushes
    code = *labelled;
  }
  if (Status exported = ExportJob(**db, job, batch.run); !exported.ok()) {
    code = RuntimeError(kCommand, "export: " + exported.ToString());
  }
  if (!batch.push_address.empty() && Push(batch, job, **db, reward_db.get()) != 0) code = 1;
  return code;
}

}  // namespace ar3l::labeler

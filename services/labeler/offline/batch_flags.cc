#include "services/labeler/offline/batch_flags.h"

#include <cstdio>
#include <filesystem>
#include <sstream>

#include "services/labeler/offline/batch_export.h"
#include "services/labeler/offline/progress.h"
#include "storage/database.h"

namespace ar3l::labeler {
namespace {

std::vector<std::string> SplitList(const std::string& text) {
  std::vector<std::string> parts;
  std::stringstream in(text);
  std::string part;
  while (std::getline(in, part, ',')) {
    if (!part.empty()) parts.push_back(part);
  }
  return parts;
}

std::string AbsolutePath(const std::string& path) {
  std::error_code error;
  const std::filesystem::path absolute = std::filesystem::weakly_canonical(path, error);
  return error ? path : absolute.string();
}

}  // namespace

void AddSourceFlags(FlagSet* set, bool allow_from_db, SourceFlags* source) {
  set->Add("dataset", TextFlag(&source->dataset));
  set->Add("tasks", [source](const std::string& value) -> Status {
    source->tasks = SplitList(value);
    if (source->tasks.empty()) return InvalidArgumentError("--tasks: empty list");
    return Status::Ok();
  });
  set->Add("goal", TextFlag(&source->goal));
  set->Add("goals-file", TextFlag(&source->goals_file));
  set->Add("limit", IntFlag("limit", 1, INT64_MAX, [source](int64_t v) { source->limit = v; }));
  if (!allow_from_db) return;
  set->Add("from-db", TextFlag(&source->from_db));
  set->Add("session", TextFlag(&source->session));
  set->Add("pairs", IntFlag("pairs", 1, 1'000'000, [source](int64_t v) { source->pairs = v; }));
  set->Add("seed", IntFlag("seed", 0, INT64_MAX,
                           [source](int64_t v) { source->seed = static_cast<uint64_t>(v); }));
}

void AddRunFlags(FlagSet* set, RunFlags* run) {
  set->Add("job", [run](const std::string& value) -> Status {
    if (value.empty()) return InvalidArgumentError("--job: must not be empty");
    run->job = value;
    return Status::Ok();
  });
  set->Add("in-flight", IntFlag("in-flight", 1, 256,
                                [run](int64_t v) { run->in_flight = static_cast<int>(v); }));
  set->Add("progress-interval", IntFlag("progress-interval", 0, 86'400, [run](int64_t v) {
             run->progress_interval = std::chrono::seconds(v);
           }));
  set->Add("export-jsonl", TextFlag(&run->export_jsonl));
  set->Add("export-csv", TextFlag(&run->export_csv));
}

std::string SourceFlagsHelp(bool allow_from_db) {
  std::string help = R"(Items:
  --dataset DIR             pair folder: DIR/<task>/<label>/<id>0.png is Image 1 and <id>1.png
                            Image 2 of pair <id>; label 1 = Image 2 better, 0 = not
  --tasks A,B               only these task folders (default all)
  --goal TEXT               the goal of every item (default: per task; built in for the tasks of
                            ../shared/datasets/vlm-pairs)
  --goals-file FILE         per-task goals, task<TAB>goal lines
  --limit N                 only the first N items (tasks by name; in a task pair ids in order,
                            label 0 then 1 for each id, so any prefix is balanced)
)";
  if (allow_from_db) {
    help +=
        R"(  --from-db PATH            a reward-server database: label pairs of a session's stored frames
  --session ID              that session (its goal unless --goal); also the --push default
  --pairs N                 distinct frame pairs to sample (default 100)
  --seed S                  sampling seed (default 1; the same seed gives the same pairs)
)";
  }
  return help;
}

std::string RunFlagsHelp(const std::string& job_default) {
  return "Run:\n"
         "  --job NAME                results are stored under this name: a rerun skips what is\n"
         "                            labelled (or answered without a label) and retries what\n"
         "                            failed; use another name when changing other settings\n"
         "                            (default " +
         job_default +
         ")\n"
         "  --in-flight N             concurrent VLM conversations (default 8)\n"
         "  --progress-interval S     off a terminal, print progress every S seconds (default 30;\n"
         "                            0 = only the summary)\n"
         "  --export-jsonl FILE       every result of the job, one JSON object per line\n"
         "  --export-csv FILE         the same as CSV\n";
}

StatusOr<std::unique_ptr<storage::Database>> OpenLabelerDatabase(const std::string& path) {
  storage::DatabaseOptions options;
  options.synchronous = storage::Synchronous::kNormal;
  options.lock_owner = "ar3l-labeler";
  return storage::Database::Open(path, options);
}

StatusOr<std::vector<BatchItem>> LoadItems(const SourceFlags& source,
                                           storage::Database* reward_db) {
  StatusOr<std::vector<BatchItem>> items = std::vector<BatchItem>();
  if (reward_db != nullptr) {
    FramePairOptions options;
    options.session_id = source.session;
    options.pairs = source.pairs;
    options.seed = source.seed;
    options.goal = source.goal;
    items = SampleFramePairs(*reward_db, options);
  } else {
    PairFolderOptions options;
    options.dir = source.dataset;
    options.tasks = source.tasks;
    options.goal = source.goal;
    if (!source.goals_file.empty()) {
      StatusOr<std::map<std::string, std::string>> goals = ReadGoalsFile(source.goals_file);
      if (!goals.ok()) return goals.status();
      options.goals = std::move(*goals);
    }
    items = ReadPairFolder(options);
  }
  if (items.ok() && source.limit && static_cast<uint64_t>(*source.limit) < items->size()) {
    items->resize(static_cast<size_t>(*source.limit));
  }
  return items;
}

std::string DefaultJobName(const std::string& prefix, const SourceFlags& source,
                           const BackendConfig& backend, bool double_check) {
  const std::string where = source.from_db.empty()
                                ? AbsolutePath(source.dataset)
                                : "db:" + AbsolutePath(source.from_db) + ":" + source.session +
                                      ":seed" + std::to_string(source.seed);
  return prefix + ":" + where + ":" + backend.kind + ":" + backend.model + ":" +
         PromptStyleName(backend.prompt_style) + (double_check ? ":double-check" : "");
}

std::optional<int> ParseCommandStart(const std::string& command,
                                     const std::vector<std::string>& args, const std::string& help,
                                     FlagSet* set, CommonOptions* common) {
  set->AddSwitch("help", [](const std::string&) { return Status::Ok(); });
  CommonFlags shared(set);
  StatusOr<std::vector<Flag>> flags = set->Split(args);
  if (!flags.ok()) return UsageError(command, flags.status().message());
  for (const Flag& flag : *flags) {
    if (flag.name == "help") {
      std::fputs(help.c_str(), stdout);
      return 0;
    }
  }
  if (Status applied = set->Apply(*flags); !applied.ok()) {
    return UsageError(command, applied.message());
  }
  StatusOr<CommonOptions> parsed = shared.Finish();
  if (!parsed.ok()) return UsageError(command, parsed.status().message());
  if (parsed->db == "off") {
    return UsageError(command,
                      command + " keeps its results in the labeler database: --db is required");
  }
  *common = std::move(*parsed);
  return std::nullopt;
}

int UsageError(const std::string& command, const std::string& message) {
  std::fprintf(stderr, "ar3l-labeler %s: %s\n(see 'ar3l-labeler %s --help')\n", command.c_str(),
               message.c_str(), command.c_str());
  return 2;
}

int RuntimeError(const std::string& command, const std::string& message) {
  std::fprintf(stderr, "ar3l-labeler %s: %s\n", command.c_str(), message.c_str());
  return 1;
}

Status ExportJob(storage::Database& db, const std::string& job, const RunFlags& run) {
  if (run.export_jsonl.empty() && run.export_csv.empty()) return Status::Ok();
  StatusOr<std::vector<storage::BatchLabelRow>> rows = db.batch_labels().List(job);
  if (!rows.ok()) return rows.status();
  if (!run.export_jsonl.empty()) AR3L_RETURN_IF_ERROR(WriteJsonl(*rows, run.export_jsonl));
  if (!run.export_csv.empty()) AR3L_RETURN_IF_ERROR(WriteCsv(*rows, run.export_csv));
  return Status::Ok();
}

JobOptions JobOptionsFor(const char* command, const std::string& job, const RunFlags& run) {
  JobOptions options;
  options.job = job;
  options.title = command;
  options.in_flight = run.in_flight;
  options.terminal = Progress::StderrIsTerminal();
  options.progress_interval = run.progress_interval;
  return options;
}

}  // namespace ar3l::labeler

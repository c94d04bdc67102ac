// The flags `batch` and `eval` share (where the items come from, how the run goes, exports)
// and the setup both do before labelling: open the databases, read the items, name the job.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "common/status.h"
#include "services/labeler/core/backends.h"
#include "services/labeler/core/cli_options.h"
#include "services/labeler/offline/batch_job.h"
#include "services/labeler/offline/pair_dataset.h"

namespace ar3l::storage {
class Database;
}

namespace ar3l::labeler {

struct SourceFlags {
  std::string dataset;  // a pair folder
  std::vector<std::string> tasks;
  std::string goal;
  std::string goals_file;
  std::string from_db;  // a reward-server database
  std::string session;
  int64_t pairs = 100;
  uint64_t seed = 1;
  std::optional<int64_t> limit;
};

struct RunFlags {
  std::string job;  // empty: derived from the source and the backend
  int in_flight = 8;
  std::chrono::seconds progress_interval{30};
  std::string export_jsonl;
  std::string export_csv;
};

// Declare the flags on a command's FlagSet. `allow_from_db` false: the reward-database flags
// are not accepted.
void AddSourceFlags(FlagSet* set, bool allow_from_db, SourceFlags* source);
void AddRunFlags(FlagSet* set, RunFlags* run);

// How `command` ("batch", "eval") runs job `job`: the run flags, a progress line redrawn when
// stderr is a terminal.
JobOptions JobOptionsFor(const char* command, const std::string& job, const RunFlags& run);

std::string SourceFlagsHelp(bool allow_from_db);
std::string RunFlagsHelp(const std::string& job_default);

// The labeler database (response cache and batch results), synchronous NORMAL: a crash loses
// nothing committed; a power loss may lose the last commits, which a rerun asks again.
StatusOr<std::unique_ptr<storage::Database>> OpenLabelerDatabase(const std::string& path);

// The items of a pair folder or (with `reward_db`) a session's frames, cut to --limit.
// INVALID_ARGUMENT for usage problems (unknown task, no goal), others for unreadable data.
StatusOr<std::vector<BatchItem>> LoadItems(const SourceFlags& source, storage::Database* reward_db);

// "<prefix>:<source>:<backend>:<model>:<prompt>", the source being the absolute dataset path
// or "db:<absolute path>:<session>:seed<S>"; ":double-check" appended with `double_check`, so
// that results with and without it live side by side.
std::string DefaultJobName(const std::string& prefix, const SourceFlags& source,
                           const BackendConfig& backend, bool double_check = false);

// The start both commands share: declares --help and the backend/labeler flags on `set`
// (which holds the command's own), splits `args`, answers --help (prints `help`), applies the
// flags into `common` and the command's fields and insists on a database (results live
// there). Returns the exit code when the command ends here.
std::optional<int> ParseCommandStart(const std::string& command,
                                     const std::vector<std::string>& args, const std::string& help,
                                     FlagSet* set, CommonOptions* common);

// Prints "ar3l-labeler <command>: <message>" and the --help hint; returns 2.
int UsageError(const std::string& command, const std::string& message);
// Prints "ar3l-labeler <command>: <message>"; returns 1.
int RuntimeError(const std::string& command, const std::string& message);

// Writes the requested exports of the job's stored results.
Status ExportJob(storage::Database& db, const std::string& job, const RunFlags& run);

}  // namespace ar3l::labeler

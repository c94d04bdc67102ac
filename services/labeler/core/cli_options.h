// Command-line options shared by `ar3l-labeler serve`, `batch` and `eval`: the backends, the
// labeler core's limits and the response-cache database. Flags take "--name value" or
// "--name=value". Backend flags (--model, --base-url, --prompt, ...) apply to the most recent
// --backend; flags before the first --backend apply to the first one. `--config FILE` reads
// "name = value" lines (flag names without "--", '#' comments) as if given first.
#pragma once

#include <string>
#include <utility>
#include <vector>

#include "common/status.h"
#include "services/labeler/core/backends.h"
#include "services/labeler/core/labeler.h"

namespace ar3l::labeler {

struct Flag {
  std::string name;   // without "--"
  std::string value;  // "true" for a boolean flag given bare
};

// Splits argv into flags. Booleans (`boolean_flags`) take no value unless written --x=false.
// INVALID_ARGUMENT for a stray positional argument or a missing value.
StatusOr<std::vector<Flag>> ParseFlags(const std::vector<std::string>& args,
                                       const std::vector<std::string>& boolean_flags);

struct CommonOptions {
  LabelerOptions labeler;
  std::vector<BackendConfig> backends;   // at least one (default: scripted)
  std::string db = "./ar3l-labeler.db";  // response cache (and batch results); "off" = none
};

// Consumes the flags it knows and returns the others in `rest` (in order) for the command.
// API keys come from --api-key-env VAR (default GEMINI_API_KEY / OPENAI_API_KEY /
// ANTHROPIC_API_KEY by backend) or --api-key-file PATH (first line); a VLM backend on its
// public endpoint without a key is an error, a custom --base-url may go without one.
StatusOr<CommonOptions> ParseCommonOptions(const std::vector<Flag>& flags, std::vector<Flag>* rest);

// Help text of the shared flags, one per line with its default.
std::string CommonOptionsHelp();

// Helpers for the commands' own flags.
StatusOr<int64_t> FlagInt(const Flag& flag, int64_t min, int64_t max);
StatusOr<double> FlagDouble(const Flag& flag, double min, double max);
StatusOr<bool> FlagBool(const Flag& flag);

}  // namespace ar3l::labeler

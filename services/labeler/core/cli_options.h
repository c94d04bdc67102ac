// Command-line options shared by `ar3l-labeler serve`, `batch` and `eval`: the backends, the
// labeler core's limits and the response-cache database, over the flags of common/flags.h
// ("--name value" or "--name=value"; `--config FILE` reads "name = value" lines as if given
// first). Backend flags (--model, --base-url, --prompt, ...) apply to the most recent
// --backend; flags before the first --backend apply to the first one.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "common/flags.h"
#include "common/status.h"
#include "services/labeler/core/backends.h"
#include "services/labeler/core/labeler.h"

namespace ar3l::labeler {

using flags::Flag;
using flags::FlagSet;

// How the labeler words its usage errors; `unknown_hint` follows "unknown flag --NAME".
flags::Wording LabelerWording(const std::string& unknown_hint = "");

struct CommonOptions {
  LabelerOptions labeler;
  std::vector<BackendConfig> backends;   // at least one (default: scripted)
  std::string db = "./ar3l-labeler.db";  // response cache (and batch results); "off" = none
};

// The shared flags, declared on a command's FlagSet; they fill the options as they come.
// API keys come from --api-key-env VAR (default GEMINI_API_KEY / OPENAI_API_KEY /
// ANTHROPIC_API_KEY by backend) or --api-key-file PATH (first line); a VLM backend on its
// public endpoint without a key is an error, a custom --base-url may go without one.
class CommonFlags {
 public:
  explicit CommonFlags(FlagSet* set);
  CommonFlags(const CommonFlags&) = delete;
  CommonFlags& operator=(const CommonFlags&) = delete;
  // Once the flags are applied: the keys resolved, every backend validated.
  StatusOr<CommonOptions> Finish();

 private:
  struct PendingBackend {
    BackendConfig config;
    std::string key_env;
    std::string key_file;
    bool any_flag = false;
  };
  CommonOptions options_;
  std::vector<PendingBackend> backends_{1};
};

// The shared flags of `flags` into the options; the others go to `rest` in order.
StatusOr<CommonOptions> ParseCommonOptions(const std::vector<Flag>& flags, std::vector<Flag>* rest);

// Help text of the shared flags, one per line with its default.
std::string CommonOptionsHelp();

// Setters for the commands' own flags: an integer in [min, max] handed to `store` (else
// INVALID_ARGUMENT `--name: "v" is not an integer in [min, max]`), a text into `*field`.
FlagSet::Setter IntFlag(const std::string& name, int64_t min, int64_t max,
                        std::function<void(int64_t)> store);
FlagSet::Setter TextFlag(std::string* field);

}  // namespace ar3l::labeler

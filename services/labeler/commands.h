// The subcommands of ar3l-labeler. Each takes argv after the subcommand name and returns the
// process exit code (0 ok, 1 runtime failure, 2 bad usage).
#pragma once

#include <string>
#include <vector>

namespace ar3l::labeler {

int RunServe(const std::vector<std::string>& args);
int RunBatch(const std::vector<std::string>& args);
int RunEval(const std::vector<std::string>& args);

}  // namespace ar3l::labeler

// Runs a command-line program (e.g. `ar3l-labeler batch ...`) as a child process for tests:
// stdout and stderr captured in files of a temp directory, environment variables added, a
// timeout; or started in the background to be killed mid-run.
#pragma once

#include <sys/types.h>

#include <chrono>
#include <string>
#include <utility>
#include <vector>

namespace ar3l::testing {

using EnvVars = std::vector<std::pair<std::string, std::string>>;

struct CommandResult {
  int exit_code = -1;  // 128 + signal when killed; -1 when it could not run
  std::string out;
  std::string err;
};

class ChildProcess {
 public:
  ChildProcess() = default;
  ~ChildProcess();  // SIGKILLs a child still running
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;

  // argv[0] is the program path. false when fork fails.
  bool Start(const std::vector<std::string>& argv, const EnvVars& env = {});
  // Waits up to `timeout`; SIGKILLs the child when it runs longer. The exit code.
  int Wait(std::chrono::milliseconds timeout);
  // SIGKILL now; the exit code (128 + 9).
  int Kill();
  bool running() const { return pid_ > 0; }
  pid_t pid() const { return pid_; }
  std::string ReadOut() const;
  std::string ReadErr() const;

 private:
  std::string dir_;
  pid_t pid_ = -1;
};

// Runs to completion (SIGKILL after `timeout`).
CommandResult RunCommand(const std::vector<std::string>& argv, const EnvVars& env = {},
                         std::chrono::milliseconds timeout = std::chrono::minutes(5));

}  // namespace ar3l::testing

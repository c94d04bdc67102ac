#include "tests/labeler/command_runner.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>

extern char** environ;

namespace ar3l::testing {
namespace {

std::string MakeTempDir() {
  const char* base = std::getenv("TMPDIR");
  std::string pattern = std::string(base && *base ? base : "/tmp") + "/ar3l-cmd-XXXXXX";
  if (mkdtemp(pattern.data()) == nullptr) return "";
  return pattern;
}

std::vector<std::string> Environment(const EnvVars& extra) {
  std::vector<std::string> env;
  for (char** entry = environ; entry != nullptr && *entry != nullptr; ++entry) {
    const std::string text = *entry;
    const std::string name = text.substr(0, text.find('='));
    bool overridden = false;
    for (const auto& [key, value] : extra) overridden = overridden || key == name;
    if (!overridden) env.push_back(text);
  }
  for (const auto& [key, value] : extra) env.push_back(key + "=" + value);
  return env;
}

std::vector<char*> Pointers(std::vector<std::string>& strings) {
  std::vector<char*> out;
  for (std::string& s : strings) out.push_back(s.data());
  out.push_back(nullptr);
  return out;
}

int ExitCode(int wait_status) {
  if (WIFEXITED(wait_status)) return WEXITSTATUS(wait_status);
  if (WIFSIGNALED(wait_status)) return 128 + WTERMSIG(wait_status);
  return -1;
}

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream out;
  out << in.rdbuf();
  return out.str();
}

}  // namespace

ChildProcess::~ChildProcess() {
  Kill();
  if (!dir_.empty()) {
    std::error_code ignored;
    std::filesystem::remove_all(dir_, ignored);
  }
}

bool ChildProcess::Start(const std::vector<std::string>& argv_strings, const EnvVars& env_vars) {
  if (dir_.empty()) dir_ = MakeTempDir();
  if (dir_.empty() || running()) return false;
  std::vector<std::string> args = argv_strings;
  std::vector<std::string> env = Environment(env_vars);
  std::vector<char*> argv = Pointers(args);
  std::vector<char*> envp = Pointers(env);
  const int out =
      ::open((dir_ + "/stdout").c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  const int err =
      ::open((dir_ + "/stderr").c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (out < 0 || err < 0) return false;
  const pid_t parent = getpid();
  const pid_t pid = fork();
  if (pid == 0) {  // child: only async-signal-safe calls from here on
    prctl(PR_SET_PDEATHSIG, SIGKILL);
    if (getppid() != parent) _exit(126);
    dup2(out, STDOUT_FILENO);
    dup2(err, STDERR_FILENO);
    execve(argv[0], argv.data(), envp.data());
    _exit(127);
  }
  ::close(out);
  ::close(err);
  if (pid < 0) return false;
  pid_ = pid;
  return true;
}

int ChildProcess::Wait(std::chrono::milliseconds timeout) {
  if (!running()) return -1;
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    int status = 0;
    const pid_t done = waitpid(pid_, &status, WNOHANG);
    if (done == pid_) {
      pid_ = -1;
      return ExitCode(status);
    }
    if (done < 0 && errno != EINTR) {
      pid_ = -1;
      return -1;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  return Kill();
}

int ChildProcess::Kill() {
  if (!running()) return -1;
  kill(pid_, SIGKILL);
  int status = 0;
  while (waitpid(pid_, &status, 0) < 0 && errno == EINTR) {
  }
  pid_ = -1;
  return ExitCode(status);
}

std::string ChildProcess::ReadOut() const { return ReadFile(dir_ + "/stdout"); }
std::string ChildProcess::ReadErr() const { return ReadFile(dir_ + "/stderr"); }

CommandResult RunCommand(const std::vector<std::string>& argv, const EnvVars& env,
                         std::chrono::milliseconds timeout) {
  ChildProcess child;
  CommandResult result;
  if (!child.Start(argv, env)) return result;
  result.exit_code = child.Wait(timeout);
  result.out = child.ReadOut();
  result.err = child.ReadErr();
  return result;
}

}  // namespace ar3l::testing

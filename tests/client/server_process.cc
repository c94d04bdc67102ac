#include "tests/client/server_process.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>

extern char** environ;

namespace ar3l::testing {
namespace {

using Clock = std::chrono::steady_clock;

std::string MakeTempDir() {
  const char* base = std::getenv("TMPDIR");
  std::string pattern = std::string(base && *base ? base : "/tmp") + "/ar3l-server-XXXXXX";
  std::vector<char> buffer(pattern.begin(), pattern.end());
  buffer.push_back('\0');
  if (mkdtemp(buffer.data()) == nullptr) return "";
  return buffer.data();
}

// The inherited environment without AR3L_AUTH_TOKEN, plus `extra`.
std::vector<std::string> Environment(
    const std::vector<std::pair<std::string, std::string>>& extra) {
  std::vector<std::string> env;
  for (char** entry = environ; entry != nullptr && *entry != nullptr; ++entry) {
    const std::string text = *entry;
    const std::string name = text.substr(0, text.find('='));
    bool overridden = name == "AR3L_AUTH_TOKEN";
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

std::string Tail(const std::string& text, size_t max_chars) {
  return text.size() <= max_chars ? text : "..." + text.substr(text.size() - max_chars);
}

}  // namespace

ServerProcess::ServerProcess(ServerProcessOptions options) : options_(std::move(options)) {
#ifdef AR3L_REWARD_SERVER_PATH
  if (options_.binary.empty()) options_.binary = AR3L_REWARD_SERVER_PATH;
#endif
  dir_ = MakeTempDir();
  db_path_ = options_.db_path.empty() ? dir_ + "/ar3l.db" : options_.db_path;
  port_file_ = dir_ + "/port";
}

ServerProcess::~ServerProcess() {
  Stop();
  if (!dir_.empty()) {
    std::error_code ignored;
    std::filesystem::remove_all(dir_, ignored);
  }
}

::testing::AssertionResult ServerProcess::Start() {
  if (dir_.empty()) return ::testing::AssertionFailure() << "cannot create a temp directory";
  if (options_.binary.empty()) return ::testing::AssertionFailure() << "no server binary";
  if (running()) return ::testing::AssertionFailure() << "already running (pid " << pid_ << ")";
  std::remove(port_file_.c_str());
  port_ = 0;
  auto spawned = Spawn();
  if (!spawned) return spawned;
  return WaitForPort();
}

::testing::AssertionResult ServerProcess::Spawn() {
  std::vector<std::string> args = {options_.binary};
  args.insert(args.end(), options_.leading_args.begin(), options_.leading_args.end());
  if (options_.standard_flags) {
    for (const char* flag : {"--listen", "127.0.0.1:0", "--db"}) args.push_back(flag);
    args.push_back(db_path_);
    args.push_back("--metrics-listen");
    args.push_back("off");
  }
  args.push_back("--port-file");
  args.push_back(port_file_);
  args.insert(args.end(), options_.extra_args.begin(), options_.extra_args.end());
  std::vector<std::string> env = Environment(options_.env);
  std::vector<char*> argv = Pointers(args);
  std::vector<char*> envp = Pointers(env);
  const int log = ::open(log_path().c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (log < 0) return ::testing::AssertionFailure() << "cannot open " << log_path();
  const pid_t parent = getpid();
  const pid_t pid = fork();
  if (pid == 0) {                      // child: only async-signal-safe calls from here on
    prctl(PR_SET_PDEATHSIG, SIGKILL);  // never outlive a crashed test
    if (getppid() != parent) _exit(126);
    dup2(log, STDOUT_FILENO);
    dup2(log, STDERR_FILENO);
    execve(argv[0], argv.data(), envp.data());
    _exit(127);
  }
  ::close(log);
  if (pid < 0) return ::testing::AssertionFailure() << "fork: " << std::strerror(errno);
  pid_ = pid;
  return ::testing::AssertionSuccess();
}

::testing::AssertionResult ServerProcess::WaitForPort() {
  const auto deadline = Clock::now() + options_.start_timeout;
  while (Clock::now() < deadline) {
    std::ifstream in(port_file_);
    if (in >> port_ && port_ > 0) return ::testing::AssertionSuccess();
    const int code = Reap(std::chrono::milliseconds(20));
    if (code >= 0) {
      return ::testing::AssertionFailure()
             << "the server exited with " << code << " before serving; log:\n"
             << Tail(ReadLog(), 4000);
    }
  }
  Kill();
  return ::testing::AssertionFailure()
         << "no port file after " << options_.start_timeout.count() << " s; log:\n"
         << Tail(ReadLog(), 4000);
}

int ServerProcess::Reap(std::chrono::milliseconds timeout) {
  const auto deadline = Clock::now() + timeout;
  for (;;) {
    int status = 0;
    const pid_t done = waitpid(pid_, &status, WNOHANG);
    if (done == pid_ || (done < 0 && errno != EINTR)) {  // exited, or not our child any more
      pid_ = -1;
      port_ = 0;
      return done > 0 ? ExitCode(status) : 255;
    }
    if (Clock::now() >= deadline) return -1;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
}

int ServerProcess::Stop(std::chrono::seconds grace) {
  if (!running()) return -1;
  kill(pid_, SIGTERM);
  const int code = Reap(grace);
  return code >= 0 ? code : Kill();
}

int ServerProcess::Kill() {
  if (!running()) return -1;
  kill(pid_, SIGKILL);
  int status = 0;
  while (waitpid(pid_, &status, 0) < 0 && errno == EINTR) {
  }
  pid_ = -1;
  port_ = 0;
  return ExitCode(status);
}

std::string ServerProcess::ReadLog() const {
  std::ifstream in(log_path());
  std::ostringstream out;
  out << in.rdbuf();
  return out.str();
}

void ServerTest::SetUp() {
  server_ = std::make_unique<ServerProcess>(Options());
  ASSERT_TRUE(server_->Start());
}

void ServerTest::TearDown() {
  if (!server_ || !server_->running()) return;
  const int code = server_->Stop();
  EXPECT_EQ(code, 0) << "server log:\n" << server_->ReadLog();
}

}  // namespace ar3l::testing

// An acknowledged label survives the process being SIGKILLed at any moment: a helper
// process inserts labels one by one and prints each id after its commit; the test kills it
// mid-stream and checks the database is intact and holds every acknowledged label.
#include <gtest/gtest.h>
#include <poll.h>
#include <signal.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <set>
#include <string>
#include <vector>

#include "storage/database.h"
#include "tests/storage/test_support.h"

#ifndef AR3L_STORAGE_LABEL_WRITER
#error "AR3L_STORAGE_LABEL_WRITER must name the storage_label_writer binary"
#endif

namespace ar3l::storage {
namespace {

using testing::StorageTest;

constexpr int kReadTimeoutMs = 20000;

// A child process whose stdout is a pipe to us. Killed and reaped on destruction if still
// running, so a failing test leaves nothing behind.
class ChildProcess {
 public:
  ChildProcess() = default;
  ~ChildProcess() {
    if (pid_ > 0) {
      kill(pid_, SIGKILL);
      Wait();
    }
    if (read_fd_ >= 0) close(read_fd_);
  }
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;

  // Returns false (with errno set) if the pipe or fork failed.
  bool Start(const std::vector<std::string>& argv) {
    int fds[2];
    if (pipe(fds) != 0) return false;
    std::vector<char*> args;
    for (const std::string& arg : argv) args.push_back(const_cast<char*>(arg.c_str()));
    args.push_back(nullptr);
    pid_ = fork();
    if (pid_ < 0) {
      close(fds[0]);
      close(fds[1]);
      return false;
    }
    if (pid_ == 0) {
      // Child: only async-signal-safe calls until exec.
      dup2(fds[1], STDOUT_FILENO);
      close(fds[0]);
      close(fds[1]);
      execv(args[0], args.data());
      _exit(127);
    }
    close(fds[1]);
    read_fd_ = fds[0];
    return true;
  }

  // Reads one complete line; false at end of file, on timeout or on error.
  bool ReadLine(std::string* line) {
    while (true) {
      const size_t newline = buffer_.find('\n');
      if (newline != std::string::npos) {
        *line = buffer_.substr(0, newline);
        buffer_.erase(0, newline + 1);
        return true;
      }
      pollfd waiting{read_fd_, POLLIN, 0};
      if (poll(&waiting, 1, kReadTimeoutMs) <= 0) return false;
      char chunk[4096];
      const ssize_t got = read(read_fd_, chunk, sizeof(chunk));
      if (got <= 0) return false;  // EOF: a partial last line is not an acknowledgement
      buffer_.append(chunk, static_cast<size_t>(got));
    }
  }

  void Kill() { kill(pid_, SIGKILL); }

  // Reaps the child; returns its wait status.
  int Wait() {
    int status = 0;
    while (waitpid(pid_, &status, 0) < 0 && errno == EINTR) {
    }
    pid_ = -1;
    return status;
  }

 private:
  pid_t pid_ = -1;
  int read_fd_ = -1;
  std::string buffer_;
};

class StorageDurabilityTest : public StorageTest {
 protected:
  // Runs the writer until `kill_after` ids were acknowledged, SIGKILLs it, and adds every id
  // it acknowledged (also those printed between our read and the kill) to `acknowledged`.
  void RunWriterAndKill(int kill_after, int delay_us, std::set<int64_t>* acknowledged) {
    ChildProcess writer;
    ASSERT_TRUE(writer.Start({AR3L_STORAGE_LABEL_WRITER, db_path_, "s1"}))
        << "cannot start " << AR3L_STORAGE_LABEL_WRITER;
    std::string line;
    int read_before_kill = 0;
    while (read_before_kill < kill_after && writer.ReadLine(&line)) {
      acknowledged->insert(std::stoll(line));
      ++read_before_kill;
    }
    usleep(static_cast<useconds_t>(delay_us));  // vary where in its next write it dies
    writer.Kill();
    while (writer.ReadLine(&line)) acknowledged->insert(std::stoll(line));
    const int status = writer.Wait();
    ASSERT_EQ(read_before_kill, kill_after) << "the writer stopped early, wait status " << status;
    EXPECT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL) << "wait status " << status;
  }

  // Every acknowledged label, with both frames, is in the reopened, intact database.
  void ExpectAllAcknowledgedLabelsPresent(const std::set<int64_t>& acknowledged) {
    AR3L_ASSERT_OK_AND_ASSIGN(std::unique_ptr<Database> db, Database::Open(db_path_));
    AR3L_ASSERT_OK(db->CheckIntegrity());
    std::set<int64_t> stored;
    int64_t after = 0;
    while (true) {
      AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LabelledPair> page,
                                db->labels().ListForSession("s1", after, 500));
      if (page.empty()) break;
      after = page.back().label.id;
      for (const LabelledPair& pair : page) {
        stored.insert(pair.label.id);
        EXPECT_EQ(pair.first.frame.data.size(), 32u * 32 * 3);
      }
    }
    for (int64_t id : acknowledged) EXPECT_EQ(stored.count(id), 1u) << "lost label " << id;
  }
};

TEST_F(StorageDurabilityTest, AcknowledgedLabelsSurviveSigkill) {
  CreateSession("s1");
  db_.reset();  // the writer is the only connection while it runs
  std::set<int64_t> acknowledged;
  const struct {
    int kill_after;
    int delay_us;
  } kKillPoints[] = {{150, 0}, {320, 700}, {90, 150}, {250, 2000}, {200, 50}};
  for (const auto& point : kKillPoints) {
    SCOPED_TRACE("kill " + std::to_string(point.delay_us) + " us after " +
                 std::to_string(point.kill_after) + " acknowledgements");
    const size_t before = acknowledged.size();
    RunWriterAndKill(point.kill_after, point.delay_us, &acknowledged);
    EXPECT_GE(acknowledged.size(), before + point.kill_after);
    ExpectAllAcknowledgedLabelsPresent(acknowledged);
  }
}

}  // namespace
}  // namespace ar3l::storage

#include "storage/database_lock.h"

#include <errno.h>
#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <cstring>
#include <ctime>
#include <utility>

namespace ar3l::storage {
namespace {

// The holder's description is one short line; more than this is not ours.
constexpr size_t kMaxDescriptionBytes = 512;

std::string HolderDescription(const std::string& owner) {
  char host[256] = {};
  if (gethostname(host, sizeof(host) - 1) != 0) std::strcpy(host, "?");
  char since[32] = {};
  const std::time_t now = std::time(nullptr);
  std::tm utc{};
  gmtime_r(&now, &utc);
  std::strftime(since, sizeof(since), "%Y-%m-%dT%H:%M:%SZ", &utc);
  return owner + " pid " + std::to_string(getpid()) + " on " + host + " since " + since;
}

std::string ReadDescription(int fd) {
  char buffer[kMaxDescriptionBytes] = {};
  const ssize_t n = pread(fd, buffer, sizeof(buffer) - 1, 0);
  if (n <= 0) return "another process";
  std::string text(buffer, static_cast<size_t>(n));
  const size_t end = text.find_first_of("\r\n");
  if (end != std::string::npos) text.resize(end);
  return text.empty() ? "another process" : text;
}

}  // namespace

StatusOr<DatabaseLock> DatabaseLock::Acquire(const std::string& database_path,
                                             const std::string& owner) {
  std::string lock_path = database_path + ".lock";
  const int fd = open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0) {
    return UnavailableError("database '" + database_path + "': cannot create lock file '" +
                            lock_path + "': " + std::strerror(errno));
  }
  if (flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int error = errno;
    std::string holder = ReadDescription(fd);
    close(fd);
    if (error == EWOULDBLOCK) {
      return FailedPreconditionError("database '" + database_path + "' is in use by " + holder +
                                     " (lock file " + lock_path + ")");
    }
    return UnavailableError("database '" + database_path + "': cannot lock '" + lock_path +
                            "': " + std::strerror(error));
  }
  // Best effort: the lock itself is the flock, the text only names the holder.
  const std::string description = HolderDescription(owner) + "\n";
  if (ftruncate(fd, 0) == 0) {
    [[maybe_unused]] ssize_t written = pwrite(fd, description.data(), description.size(), 0);
  }
  return DatabaseLock(fd, std::move(lock_path));
}

DatabaseLock::DatabaseLock(DatabaseLock&& other) noexcept
    : fd_(std::exchange(other.fd_, -1)), lock_path_(std::move(other.lock_path_)) {}

DatabaseLock& DatabaseLock::operator=(DatabaseLock&& other) noexcept {
  if (this != &other) {
    if (fd_ >= 0) close(fd_);
    fd_ = std::exchange(other.fd_, -1);
    lock_path_ = std::move(other.lock_path_);
  }
  return *this;
}

// The file stays: removing it would race a newcomer that opened it before the unlink and
// then locks an orphaned inode while a third process creates a fresh file.
DatabaseLock::~DatabaseLock() {
  if (fd_ >= 0) close(fd_);  // closing releases the flock
}

}  // namespace ar3l::storage

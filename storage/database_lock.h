// One process at a time per database: an exclusive flock(2) on "<database>.lock", held for
// the lock object's life and released by the kernel when the process dies (a SIGKILL leaves
// no stale lock). Two reward servers on one file both served and trained the same sessions,
// whose counters then diverged and checkpoint versions collided; with the lock the second
// one fails at start, naming the first. Readers that open the database directly (sqlite3,
// `.backup`, `labeler batch --from-db`) do not take it and are not affected.
#pragma once

#include <string>

#include "common/status.h"

namespace ar3l::storage {

class DatabaseLock {
 public:
  // Takes the lock beside `database_path` without waiting and writes the holder's
  // description into the file: `owner` (e.g. "ar3l-reward-server"), pid, host and start
  // time. FAILED_PRECONDITION when another process holds it, with the description that
  // process wrote ("database '/data/ar3l.db' is in use by ar3l-reward-server pid 41 on
  // node-1 since 2026-12-18T16:00:00Z (lock file /data/ar3l.db.lock)"); UNAVAILABLE when the
  // lock file cannot be created.
  static StatusOr<DatabaseLock> Acquire(const std::string& database_path, const std::string& owner);

  DatabaseLock(DatabaseLock&& other) noexcept;
  DatabaseLock& operator=(DatabaseLock&& other) noexcept;
  DatabaseLock(const DatabaseLock&) = delete;
  DatabaseLock& operator=(const DatabaseLock&) = delete;
  ~DatabaseLock();

  const std::string& lock_path() const { return lock_path_; }

 private:
  DatabaseLock(int fd, std::string lock_path) : fd_(fd), lock_path_(std::move(lock_path)) {}

  int fd_ = -1;
  std::string lock_path_;
};

}  // namespace ar3l::storage

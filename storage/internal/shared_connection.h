// The one connection a Database owns, its mutex, and the options every repository reads.
#pragma once

#include <mutex>

#include "storage/internal/sqlite.h"
#include "storage/options.h"

namespace ar3l::storage::internal {

// A Connection with its lock held; repositories keep one for the whole of a method, so a
// method's statements and its transaction never interleave with another thread's.
class LockedConnection {
 public:
  LockedConnection(std::mutex& mutex, Connection& conn) : lock_(mutex), conn_(conn) {}
  Connection& operator*() const { return conn_; }
  Connection* operator->() const { return &conn_; }

 private:
  std::unique_lock<std::mutex> lock_;
  Connection& conn_;
};

class SharedConnection {
 public:
  SharedConnection(SqliteHandle db, const DatabaseOptions& options)
      : connection_(std::move(db)), options_(options) {}

  LockedConnection Lock() { return LockedConnection(mutex_, connection_); }
  const DatabaseOptions& options() const { return options_; }

 private:
  std::mutex mutex_;
  Connection connection_;
  const DatabaseOptions options_;
};

}  // namespace ar3l::storage::internal

// The one connection a Database owns, its mutex, and the options every repository reads.
#pragma once

#include "common/mutex.h"
#include "storage/internal/sqlite.h"
#include "storage/options.h"

namespace ar3l::storage::internal {

// A Connection with its lock held; repositories keep one for the whole of a method, so a
// method's statements and its transaction never interleave with another thread's.
class LockedConnection {
 public:
  // Holds `mutex` (which guards `conn`) until destroyed. Not movable: a method keeps it in
  // one scope (SharedConnection::Lock's prvalue is elided into it).
  LockedConnection(Mutex* mutex, Connection& conn) AR3L_NO_THREAD_SAFETY_ANALYSIS
      : mutex_(mutex), conn_(conn) {
    mutex_->Lock();
  }
  ~LockedConnection() AR3L_NO_THREAD_SAFETY_ANALYSIS { mutex_->Unlock(); }
  LockedConnection(const LockedConnection&) = delete;
  LockedConnection& operator=(const LockedConnection&) = delete;

  Connection& operator*() const { return conn_; }
  Connection* operator->() const { return &conn_; }

 private:
  Mutex* const mutex_;
  Connection& conn_;
};

class SharedConnection {
 public:
  SharedConnection(SqliteHandle db, const DatabaseOptions& options)
      : connection_(std::move(db)), options_(options) {}

  // The connection, locked for the life of the result. (The analysis cannot follow a lock
  // handed out in a returned object; connection_ is reached nowhere else.)
  LockedConnection Lock() AR3L_NO_THREAD_SAFETY_ANALYSIS {
    return LockedConnection(&mutex_, connection_);
  }
  const DatabaseOptions& options() const { return options_; }

 private:
  Mutex mutex_;
  Connection connection_ AR3L_GUARDED_BY(mutex_);
  const DatabaseOptions options_;
};

}  // namespace ar3l::storage::internal

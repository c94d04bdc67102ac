// The storage layer's entry point: one SQLite database per service, opened with
// Database::Open, its tables reached through typed repositories. All SQL of AR3L lives in
// storage/. A Database owns one connection guarded by a mutex: share one Database between
// threads; every method of it and of its repositories is safe to call concurrently. Several
// processes may also open the same file (WAL journal, busy timeout, BEGIN IMMEDIATE).
//
//   StatusOr<std::unique_ptr<Database>> db = Database::Open("/var/lib/ar3l/reward.db");
//   if (!db.ok()) return db.status();
//   Session session;
//   session.id = "s1";
//   session.goal = "open the drawer";
//   StatusOr<Session> created = (*db)->sessions().Create(session, now_ms);
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>

#include "common/status.h"
#include "storage/batch_labels.h"
#include "storage/checkpoints.h"
#include "storage/database_lock.h"
#include "storage/frames.h"
#include "storage/labels.h"
#include "storage/options.h"
#include "storage/queries.h"
#include "storage/sessions.h"
#include "storage/types.h"
#include "storage/vlm_cache.h"

namespace ar3l::storage {

// What the open connection is actually running with (PRAGMA values), for logs and tests.
struct DatabaseInfo {
  int64_t schema_version = 0;  // PRAGMA user_version
  std::string journal_mode;    // "wal" ("memory" for :memory:)
  int64_t synchronous = 0;     // 0 OFF, 1 NORMAL, 2 FULL, 3 EXTRA
  bool foreign_keys = false;
  int64_t busy_timeout_ms = 0;
  int64_t page_size = 0;
  int64_t page_count = 0;
};

class Database {
  // Only Open can name PassKey, so only Open constructs (through make_unique).
  struct PassKey {};

 public:
  // Opens (creating if needed) and migrates the database at `path`; ":memory:" gives a
  // private in-memory database. FAILED_PRECONDITION when the file is not an AR3L database
  // (e.g. garbage) or has a newer schema than this build knows, or when options.lock_owner
  // is set and another process holds the file's lock; INVALID_ARGUMENT for an empty path or
  // bad options.
  static StatusOr<std::unique_ptr<Database>> Open(const std::string& path,
                                                  const DatabaseOptions& options = {});
  // The schema version this build migrates to.
  static int LatestSchemaVersion();

  Database(PassKey, std::string path, std::optional<DatabaseLock> lock,
           std::unique_ptr<internal::SharedConnection> shared);
  ~Database();
  Database(const Database&) = delete;
  Database& operator=(const Database&) = delete;

  SessionRepository& sessions() { return sessions_; }
  FrameRepository& frames() { return frames_; }
  QueryRepository& queries() { return queries_; }
  LabelRepository& labels() { return labels_; }
  CheckpointRepository& checkpoints() { return checkpoints_; }
  VlmCacheRepository& vlm_cache() { return vlm_cache_; }
  BatchLabelRepository& batch_labels() { return batch_labels_; }

  // Copies the live database to `path` (overwriting it) with SQLite's online backup API, a
  // batch of pages at a time, letting other threads' calls run between batches. The copy is
  // a consistent snapshot as of the end of the backup.
  Status BackupTo(const std::string& path);
  // PRAGMA integrity_check; DATA_LOSS with SQLite's findings unless the file is sound.
  Status CheckIntegrity();
  StatusOr<DatabaseInfo> Describe();

  const std::string& path() const { return path_; }
  const DatabaseOptions& options() const;

 private:
  const std::string path_;
  // Declared before the connection so that it is released after SQLite has closed the file.
  std::optional<DatabaseLock> lock_;
  const std::unique_ptr<internal::SharedConnection> shared_;
  SessionRepository sessions_;
  FrameRepository frames_;
  QueryRepository queries_;
  LabelRepository labels_;
  CheckpointRepository checkpoints_;
  VlmCacheRepository vlm_cache_;
  BatchLabelRepository batch_labels_;
};

}  // namespace ar3l::storage

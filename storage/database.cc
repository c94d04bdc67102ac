#include "storage/database.h"

#include <cstdint>
#include <utility>

#include "storage/internal/schema.h"
#include "storage/internal/shared_connection.h"
#include "storage/internal/sqlite.h"

namespace ar3l::storage {
namespace {

using internal::Connection;

// Pages copied per backup step; the mutex is released between steps.
constexpr int kBackupPagesPerStep = 256;
constexpr int kBackupRetrySleepMs = 10;
// Findings of integrity_check quoted in the error.
constexpr int kMaxIntegrityFindings = 10;

const char* SynchronousPragma(Synchronous synchronous) {
  switch (synchronous) {
    case Synchronous::kOff: return "PRAGMA synchronous = OFF";
    case Synchronous::kNormal: return "PRAGMA synchronous = NORMAL";
    case Synchronous::kFull: return "PRAGMA synchronous = FULL";
    case Synchronous::kExtra: return "PRAGMA synchronous = EXTRA";
  }
  return nullptr;
}

Status ValidateOpenArguments(const std::string& path, const DatabaseOptions& options) {
  // SQLite would quietly open a temporary database for "".
  if (path.empty()) return InvalidArgumentError("database path must not be empty");
  if (options.busy_timeout.count() < 0 || options.busy_timeout.count() > INT32_MAX) {
    return InvalidArgumentError("busy_timeout must be between 0 and INT32_MAX ms");
  }
  if (SynchronousPragma(options.synchronous) == nullptr) {
    return InvalidArgumentError("unknown synchronous mode");
  }
  if (options.max_query_attempts < 1) {
    return InvalidArgumentError("max_query_attempts must be >= 1");
  }
  return Status::Ok();
}

Status EnableWal(Connection& conn) {
  // Also the first statement to read the file, so a garbage file fails here ("file is not a
  // database").
  AR3L_ASSIGN_OR_RETURN(std::string mode, conn.QueryText("PRAGMA journal_mode = WAL"));
  if (mode != "wal" && mode != "memory") {
    return FailedPreconditionError("could not switch the journal to WAL (got '" + mode + "')");
  }
  return Status::Ok();
}

Status EnableForeignKeys(Connection& conn) {
  AR3L_RETURN_IF_ERROR(conn.Execute("PRAGMA foreign_keys = ON"));
  AR3L_ASSIGN_OR_RETURN(int64_t enabled, conn.QueryInt64("PRAGMA foreign_keys"));
  if (enabled != 1) return FailedPreconditionError("SQLite refused to enable foreign keys");
  return Status::Ok();
}

Status Configure(Connection& conn, const DatabaseOptions& options) {
  sqlite3_busy_timeout(conn.raw(), static_cast<int>(options.busy_timeout.count()));
  AR3L_RETURN_IF_ERROR(EnableWal(conn));
  AR3L_RETURN_IF_ERROR(conn.Execute(SynchronousPragma(options.synchronous)));
  return EnableForeignKeys(conn);
}

// Errors while opening name the file, since the caller may open several.
Status WithPath(const std::string& path, const Status& status) {
  if (status.ok()) return status;
  return Status(status.code(), "database '" + path + "': " + status.message());
}

}  // namespace

StatusOr<std::unique_ptr<Database>> Database::Open(const std::string& path,
                                                   const DatabaseOptions& options) {
  AR3L_RETURN_IF_ERROR(ValidateOpenArguments(path, options));
  std::optional<DatabaseLock> lock;
  if (!options.lock_owner.empty() && path != ":memory:") {
    StatusOr<DatabaseLock> taken = DatabaseLock::Acquire(path, options.lock_owner);
    if (!taken.ok()) return taken.status();
    lock.emplace(std::move(*taken));
  }
  AR3L_ASSIGN_OR_RETURN(internal::SqliteHandle handle, internal::OpenSqlite(path));
  auto shared = std::make_unique<internal::SharedConnection>(std::move(handle), options);
  {
    internal::LockedConnection conn = shared->Lock();
    AR3L_RETURN_IF_ERROR(WithPath(path, Configure(*conn, options)));
    AR3L_RETURN_IF_ERROR(WithPath(path, internal::Migrate(*conn, internal::Migrations())));
  }
  return std::make_unique<Database>(PassKey{}, path, std::move(lock), std::move(shared));
}

int Database::LatestSchemaVersion() { return internal::LatestSchemaVersion(); }

Database::Database(PassKey, std::string path, std::optional<DatabaseLock> lock,
                   std::unique_ptr<internal::SharedConnection> shared)
    : path_(std::move(path)),
      lock_(std::move(lock)),
      shared_(std::move(shared)),
      sessions_(*shared_),
      frames_(*shared_),
      queries_(*shared_),
      labels_(*shared_),
      checkpoints_(*shared_),
      vlm_cache_(*shared_),
      batch_labels_(*shared_) {}

Database::~Database() = default;

const DatabaseOptions& Database::options() const { return shared_->options(); }

Status Database::BackupTo(const std::string& path) {
  if (path.empty()) return InvalidArgumentError("backup path must not be empty");
  AR3L_ASSIGN_OR_RETURN(internal::SqliteHandle destination, internal::OpenSqlite(path));
  internal::BackupHandle backup;
  {
    internal::LockedConnection locked = shared_->Lock();
    backup.reset(sqlite3_backup_init(destination.get(), "main", locked->raw(), "main"));
  }
  if (backup == nullptr) {
    return internal::SqliteError(destination.get(), sqlite3_errcode(destination.get()),
                                 "backup to '" + path + "'");
  }
  const int64_t max_busy_retries = options().busy_timeout.count() / kBackupRetrySleepMs + 1;
  int64_t busy_retries = 0;
  int rc = SQLITE_OK;
  while (rc != SQLITE_DONE) {
    {
      // Writes made through our own connection between steps are copied too, so the lock
      // is only held for one step at a time.
      internal::LockedConnection locked = shared_->Lock();
      rc = sqlite3_backup_step(backup.get(), kBackupPagesPerStep);
    }
    const bool busy = rc == SQLITE_BUSY || rc == SQLITE_LOCKED;
    if (busy && ++busy_retries <= max_busy_retries) {
      sqlite3_sleep(kBackupRetrySleepMs);  // another process holds a lock
      continue;
    }
    if (rc != SQLITE_OK && rc != SQLITE_DONE) break;
  }
  {
    internal::LockedConnection locked = shared_->Lock();
    const int finish_rc = sqlite3_backup_finish(backup.release());
    if (rc == SQLITE_DONE) rc = finish_rc;
  }
  if (rc != SQLITE_OK) {
    return internal::SqliteError(destination.get(), rc, "backup to '" + path + "'");
  }
  return Status::Ok();
}

Status Database::CheckIntegrity() {
  internal::LockedConnection conn = shared_->Lock();
  AR3L_ASSIGN_OR_RETURN(internal::Statement stmt, conn->Prepare("PRAGMA integrity_check"));
  std::string findings;
  int count = 0;
  while (true) {
    AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
    if (!has_row) break;
    const std::string finding = stmt.ColumnText(0);
    if (finding == "ok") return Status::Ok();
    if (count++ < kMaxIntegrityFindings) findings += (findings.empty() ? "" : "; ") + finding;
  }
  return DataLossError("integrity_check of '" + path_ + "' failed: " + findings);
}

StatusOr<DatabaseInfo> Database::Describe() {
  internal::LockedConnection conn = shared_->Lock();
  DatabaseInfo info;
  AR3L_ASSIGN_OR_RETURN(info.schema_version, conn->QueryInt64("PRAGMA user_version"));
  AR3L_ASSIGN_OR_RETURN(info.journal_mode, conn->QueryText("PRAGMA journal_mode"));
  AR3L_ASSIGN_OR_RETURN(info.synchronous, conn->QueryInt64("PRAGMA synchronous"));
  AR3L_ASSIGN_OR_RETURN(int64_t foreign_keys, conn->QueryInt64("PRAGMA foreign_keys"));
  info.foreign_keys = foreign_keys == 1;
  AR3L_ASSIGN_OR_RETURN(info.busy_timeout_ms, conn->QueryInt64("PRAGMA busy_timeout"));
  AR3L_ASSIGN_OR_RETURN(info.page_size, conn->QueryInt64("PRAGMA page_size"));
  AR3L_ASSIGN_OR_RETURN(info.page_count, conn->QueryInt64("PRAGMA page_count"));
  return info;
}

}  // namespace ar3l::storage

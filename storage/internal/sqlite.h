// Thin RAII layer over the SQLite C API, private to storage/: handles with custom deleters,
// a cached prepared-statement wrapper, transactions and savepoints, and the mapping of
// SQLite result codes onto ar3l::Status. Nothing outside storage/ includes this.
#pragma once

#include <sqlite3.h>

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <unordered_map>

#include "common/status.h"  // AR3L_ASSIGN_OR_RETURN, used by every repository

namespace ar3l::storage::internal {

struct SqliteCloser {
  void operator()(sqlite3* db) const { sqlite3_close_v2(db); }
};
struct StatementFinalizer {
  void operator()(sqlite3_stmt* stmt) const { sqlite3_finalize(stmt); }
};
struct BackupFinisher {
  void operator()(sqlite3_backup* backup) const { sqlite3_backup_finish(backup); }
};
using SqliteHandle = std::unique_ptr<sqlite3, SqliteCloser>;
using StatementHandle = std::unique_ptr<sqlite3_stmt, StatementFinalizer>;
using BackupHandle = std::unique_ptr<sqlite3_backup, BackupFinisher>;

// The Status code for an (extended) SQLite result code, e.g. UNIQUE -> ALREADY_EXISTS.
StatusCode StatusCodeForSqliteResult(int result_code);
// "<context>: <sqlite message>" with the mapped code. `db` may be null.
Status SqliteError(sqlite3* db, int result_code, std::string_view context);

// Opens `path` read-write (creating it) with extended result codes on.
StatusOr<SqliteHandle> OpenSqlite(const std::string& path);

// A prepared statement borrowed from a Connection's cache (or owned when the cached one is
// already in use). Binding errors are remembered and reported by the next Step()/Run(), so
// call sites can chain binds. Destruction resets the statement and clears its bindings.
class Statement {
 public:
  Statement(sqlite3* db, sqlite3_stmt* stmt, bool* in_use, StatementHandle owned);
  ~Statement();
  Statement(Statement&& other) noexcept;
  Statement& operator=(Statement&&) = delete;
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;

  // Parameter indexes are 1-based, as in SQLite.
  Statement& BindInt64(int index, int64_t value);
  Statement& BindDouble(int index, double value);
  Statement& BindNull(int index);
  Statement& BindOptionalDouble(int index, const std::optional<double>& value);
  Statement& BindOptionalInt64(int index, const std::optional<int64_t>& value);
  // Text is copied by SQLite.
  Statement& BindText(int index, std::string_view value);
  // Blobs are not copied (they can be tens of MiB): `value` must outlive the statement's use,
  // hence no temporaries.
  Statement& BindBlob(int index, const std::string& value);
  Statement& BindBlob(int index, std::string&& value) = delete;

  // Advances one row: true when a row is available, false when done.
  StatusOr<bool> Step();
  // Steps until done, ignoring any rows.
  Status Run();

  int64_t ColumnInt64(int column) const;
  double ColumnDouble(int column) const;
  bool ColumnIsNull(int column) const;
  std::optional<double> ColumnOptionalDouble(int column) const;
  std::optional<int64_t> ColumnOptionalInt64(int column) const;
  std::string ColumnText(int column) const;
  std::string ColumnBlob(int column) const;

  // The extended result code of the last failed bind or step (SQLITE_OK if none), so a
  // caller can turn e.g. a FOREIGN KEY failure into a message naming the missing row.
  int last_error_code() const { return last_error_code_; }

 private:
  void RecordBindResult(int result_code);

  sqlite3* db_;
  sqlite3_stmt* stmt_;
  bool* in_use_;  // the cache slot's flag, null for owned statements
  StatementHandle owned_;
  int last_error_code_ = SQLITE_OK;
  Status bind_error_;
};

// One SQLite connection plus its prepared-statement cache. Not thread-safe by itself: the
// Database guards it with a mutex.
class Connection {
 public:
  explicit Connection(SqliteHandle db) : db_(std::move(db)) {}
  Connection(const Connection&) = delete;
  Connection& operator=(const Connection&) = delete;

  // Prepares `sql` (one statement) once per connection and hands out the cached copy.
  StatusOr<Statement> Prepare(const std::string& sql);
  // Prepares and runs a single statement that returns no interesting rows.
  Status Execute(const std::string& sql);
  // Runs a script of several statements, uncached (migrations).
  Status ExecuteScript(std::string_view script);
  // Runs a statement that yields one row with one value.
  StatusOr<int64_t> QueryInt64(const std::string& sql);
  StatusOr<std::string> QueryText(const std::string& sql);

  int64_t changes() const { return sqlite3_changes64(db_.get()); }
  int64_t last_insert_rowid() const { return sqlite3_last_insert_rowid(db_.get()); }
  bool in_transaction() const { return sqlite3_get_autocommit(db_.get()) == 0; }
  sqlite3* raw() const { return db_.get(); }

 private:
  struct CachedStatement {
    StatementHandle handle;
    bool in_use = false;
  };
  StatusOr<StatementHandle> PrepareHandle(const std::string& sql, unsigned flags);

  // Declared first so it is destroyed last, after every cached statement is finalized.
  SqliteHandle db_;
  std::unordered_map<std::string, CachedStatement> cache_;
};

// BEGIN IMMEDIATE ... COMMIT; rolls back on destruction unless committed. IMMEDIATE takes
// the write lock up front, so two connections never deadlock upgrading read locks.
class Transaction {
 public:
  explicit Transaction(Connection& conn) : conn_(conn) {}
  ~Transaction();
  Transaction(const Transaction&) = delete;
  Transaction& operator=(const Transaction&) = delete;

  Status Begin();
  Status Commit();

 private:
  Connection& conn_;
  bool active_ = false;
};

// A nested unit inside a Transaction (one item of a batch): rolls back its own writes on
// destruction unless released.
class Savepoint {
 public:
  explicit Savepoint(Connection& conn) : conn_(conn) {}
  ~Savepoint();
  Savepoint(const Savepoint&) = delete;
  Savepoint& operator=(const Savepoint&) = delete;

  Status Begin();
  Status Release();

 private:
  Connection& conn_;
  bool active_ = false;
};

}  // namespace ar3l::storage::internal

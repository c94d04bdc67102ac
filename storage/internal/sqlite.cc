#include "storage/internal/sqlite.h"

#include <utility>

namespace ar3l::storage::internal {
namespace {

constexpr size_t kMaxSqlInMessage = 60;

// Error messages quote the start of the SQL so a failure says which statement it was.
std::string SqlSnippet(std::string_view sql) {
  std::string snippet(sql.substr(0, kMaxSqlInMessage));
  for (char& c : snippet) {
    if (c == '\n') c = ' ';
  }
  if (sql.size() > kMaxSqlInMessage) snippet += "...";
  return snippet;
}

}  // namespace

StatusCode StatusCodeForSqliteResult(int result_code) {
  switch (result_code) {
    case SQLITE_OK:
    case SQLITE_ROW:
    case SQLITE_DONE: return StatusCode::kOk;
    case SQLITE_CONSTRAINT_UNIQUE:
    case SQLITE_CONSTRAINT_PRIMARYKEY: return StatusCode::kAlreadyExists;
    case SQLITE_CONSTRAINT_FOREIGNKEY: return StatusCode::kFailedPrecondition;
    default: break;
  }
  switch (result_code & 0xff) {  // the primary code
    case SQLITE_CONSTRAINT:
    case SQLITE_TOOBIG:
    case SQLITE_MISMATCH:
    case SQLITE_RANGE: return StatusCode::kInvalidArgument;
    case SQLITE_BUSY:
    case SQLITE_LOCKED:
    case SQLITE_IOERR:
    case SQLITE_PROTOCOL: return StatusCode::kUnavailable;
    case SQLITE_FULL:
    case SQLITE_NOMEM: return StatusCode::kResourceExhausted;
    case SQLITE_CORRUPT: return StatusCode::kDataLoss;
    case SQLITE_PERM:
    case SQLITE_READONLY:
    case SQLITE_AUTH: return StatusCode::kPermissionDenied;
    case SQLITE_CANTOPEN:
    case SQLITE_NOTADB: return StatusCode::kFailedPrecondition;
    case SQLITE_INTERRUPT:
    case SQLITE_ABORT: return StatusCode::kAborted;
    default: return StatusCode::kInternal;
  }
}

Status SqliteError(sqlite3* db, int result_code, std::string_view context) {
  std::string message(context);
  message += ": ";
  // sqlite3_errmsg describes the most recent failure on `db`; fall back to the generic text.
  message += db != nullptr ? sqlite3_errmsg(db) : sqlite3_errstr(result_code);
  return Status(StatusCodeForSqliteResult(result_code), std::move(message));
}

StatusOr<SqliteHandle> OpenSqlite(const std::string& path) {
  sqlite3* raw = nullptr;
  const int flags = SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_EXRESCODE;
  const int rc = sqlite3_open_v2(path.c_str(), &raw, flags, nullptr);
  SqliteHandle db(raw);  // owns the handle even when opening failed
  if (rc != SQLITE_OK) return SqliteError(db.get(), rc, "open '" + path + "'");
  sqlite3_extended_result_codes(db.get(), 1);
  return db;
}

// ---- Statement ------------------------------------------------------------------------------

Statement::Statement(sqlite3* db, sqlite3_stmt* stmt, bool* in_use, StatementHandle owned)
    : db_(db), stmt_(stmt), in_use_(in_use), owned_(std::move(owned)) {}

Statement::Statement(Statement&& other) noexcept
    : db_(other.db_),
      stmt_(std::exchange(other.stmt_, nullptr)),
      in_use_(std::exchange(other.in_use_, nullptr)),
      owned_(std::move(other.owned_)),
      last_error_code_(other.last_error_code_),
      bind_error_(std::move(other.bind_error_)) {}

Statement::~Statement() {
  if (stmt_ == nullptr) return;
  // Resetting ends any read the statement holds open and makes it reusable.
  sqlite3_reset(stmt_);
  sqlite3_clear_bindings(stmt_);
  if (in_use_ != nullptr) *in_use_ = false;
}

void Statement::RecordBindResult(int result_code) {
  if (result_code == SQLITE_OK || !bind_error_.ok()) return;
  last_error_code_ = result_code;
  bind_error_ = SqliteError(db_, result_code, "bind for " + SqlSnippet(sqlite3_sql(stmt_)));
}

Statement& Statement::BindInt64(int index, int64_t value) {
  RecordBindResult(sqlite3_bind_int64(stmt_, index, value));
  return *this;
}

Statement& Statement::BindDouble(int index, double value) {
  RecordBindResult(sqlite3_bind_double(stmt_, index, value));
  return *this;
}

Statement& Statement::BindNull(int index) {
  RecordBindResult(sqlite3_bind_null(stmt_, index));
  return *this;
}

Statement& Statement::BindOptionalDouble(int index, const std::optional<double>& value) {
  return value.has_value() ? BindDouble(index, *value) : BindNull(index);
}

Statement& Statement::BindOptionalInt64(int index, const std::optional<int64_t>& value) {
  return value.has_value() ? BindInt64(index, *value) : BindNull(index);
}

Statement& Statement::BindText(int index, std::string_view value) {
  // A null data pointer would bind SQL NULL; an empty string must stay an empty string.
  const char* data = value.data() != nullptr ? value.data() : "";
  RecordBindResult(
      sqlite3_bind_text64(stmt_, index, data, value.size(), SQLITE_TRANSIENT, SQLITE_UTF8));
  return *this;
}

Statement& Statement::BindBlob(int index, const std::string& value) {
  // SQLITE_STATIC: no copy of large payloads; the caller keeps `value` alive.
  RecordBindResult(sqlite3_bind_blob64(stmt_, index, value.data(), value.size(), SQLITE_STATIC));
  return *this;
}

StatusOr<bool> Statement::Step() {
  if (!bind_error_.ok()) return bind_error_;
  const int rc = sqlite3_step(stmt_);
  if (rc == SQLITE_ROW) return true;
  if (rc == SQLITE_DONE) return false;
  last_error_code_ = rc;
  return SqliteError(db_, rc, SqlSnippet(sqlite3_sql(stmt_)));
}

Status Statement::Run() {
  while (true) {
    StatusOr<bool> row = Step();
    if (!row.ok()) return row.status();
    if (!*row) return Status::Ok();
  }
}

int64_t Statement::ColumnInt64(int column) const { return sqlite3_column_int64(stmt_, column); }

double Statement::ColumnDouble(int column) const { return sqlite3_column_double(stmt_, column); }

bool Statement::ColumnIsNull(int column) const {
  return sqlite3_column_type(stmt_, column) == SQLITE_NULL;
}

std::optional<double> Statement::ColumnOptionalDouble(int column) const {
  if (ColumnIsNull(column)) return std::nullopt;
  return ColumnDouble(column);
}

std::optional<int64_t> Statement::ColumnOptionalInt64(int column) const {
  if (ColumnIsNull(column)) return std::nullopt;
  return ColumnInt64(column);
}

std::string Statement::ColumnText(int column) const {
  // Pointer first, then size: the documented order that avoids a second conversion.
  const auto* text = reinterpret_cast<const char*>(sqlite3_column_text(stmt_, column));
  const int size = sqlite3_column_bytes(stmt_, column);
  return text == nullptr ? std::string() : std::string(text, static_cast<size_t>(size));
}

std::string Statement::ColumnBlob(int column) const {
  const auto* data = static_cast<const char*>(sqlite3_column_blob(stmt_, column));
  const int size = sqlite3_column_bytes(stmt_, column);
  return data == nullptr ? std::string() : std::string(data, static_cast<size_t>(size));
}

// ---- Connection -----------------------------------------------------------------------------

StatusOr<StatementHandle> Connection::PrepareHandle(const std::string& sql, unsigned flags) {
  sqlite3_stmt* raw = nullptr;
  const int rc =
      sqlite3_prepare_v3(db_.get(), sql.data(), static_cast<int>(sql.size()), flags, &raw, nullptr);
  StatementHandle stmt(raw);
  if (rc != SQLITE_OK) return SqliteError(db_.get(), rc, "prepare " + SqlSnippet(sql));
  if (stmt == nullptr) return InternalError("prepare " + SqlSnippet(sql) + ": empty statement");
  return stmt;
}

StatusOr<Statement> Connection::Prepare(const std::string& sql) {
  auto it = cache_.find(sql);
  if (it == cache_.end()) {
    AR3L_ASSIGN_OR_RETURN(StatementHandle handle, PrepareHandle(sql, SQLITE_PREPARE_PERSISTENT));
    it = cache_.emplace(sql, CachedStatement{std::move(handle), false}).first;
  }
  CachedStatement& cached = it->second;
  if (cached.in_use) {
    // The same SQL is already stepping further up the stack: use a private copy.
    AR3L_ASSIGN_OR_RETURN(StatementHandle handle, PrepareHandle(sql, 0));
    sqlite3_stmt* raw = handle.get();
    return Statement(db_.get(), raw, nullptr, std::move(handle));
  }
  cached.in_use = true;
  return Statement(db_.get(), cached.handle.get(), &cached.in_use, nullptr);
}

Status Connection::Execute(const std::string& sql) {
  AR3L_ASSIGN_OR_RETURN(Statement stmt, Prepare(sql));
  return stmt.Run();
}

Status Connection::ExecuteScript(std::string_view script) {
  const char* next = script.data();
  const char* end = script.data() + script.size();
  while (next < end) {
    sqlite3_stmt* raw = nullptr;
    const char* tail = nullptr;
    const int rc = sqlite3_prepare_v2(db_.get(), next, static_cast<int>(end - next), &raw, &tail);
    StatementHandle handle(raw);
    if (rc != SQLITE_OK) {
      return SqliteError(db_.get(), rc,
                         "prepare " + SqlSnippet(std::string_view(next, end - next)));
    }
    next = tail;
    if (handle == nullptr) continue;  // whitespace or a comment
    Statement stmt(db_.get(), handle.get(), nullptr, nullptr);
    AR3L_RETURN_IF_ERROR(stmt.Run());
  }
  return Status::Ok();
}

StatusOr<int64_t> Connection::QueryInt64(const std::string& sql) {
  AR3L_ASSIGN_OR_RETURN(Statement stmt, Prepare(sql));
  AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
  if (!has_row) return InternalError(SqlSnippet(sql) + ": returned no row");
  return stmt.ColumnInt64(0);
}

StatusOr<std::string> Connection::QueryText(const std::string& sql) {
  AR3L_ASSIGN_OR_RETURN(Statement stmt, Prepare(sql));
  AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
  if (!has_row) return InternalError(SqlSnippet(sql) + ": returned no row");
  return stmt.ColumnText(0);
}

// ---- Transaction and Savepoint --------------------------------------------------------------

Transaction::~Transaction() {
  // Some errors (disk full, I/O) already rolled SQLite back; only roll back what is open.
  if (active_ && conn_.in_transaction()) (void)conn_.Execute("ROLLBACK");
}

Status Transaction::Begin() {
  AR3L_RETURN_IF_ERROR(conn_.Execute("BEGIN IMMEDIATE"));
  active_ = true;
  return Status::Ok();
}

Status Transaction::Commit() {
  AR3L_RETURN_IF_ERROR(conn_.Execute("COMMIT"));
  active_ = false;
  return Status::Ok();
}

Savepoint::~Savepoint() {
  if (!active_ || !conn_.in_transaction()) return;
  (void)conn_.Execute("ROLLBACK TO item");
  (void)conn_.Execute("RELEASE item");
}

Status Savepoint::Begin() {
  AR3L_RETURN_IF_ERROR(conn_.Execute("SAVEPOINT item"));
  active_ = true;
  return Status::Ok();
}

Status Savepoint::Release() {
  AR3L_RETURN_IF_ERROR(conn_.Execute("RELEASE item"));
  active_ = false;
  return Status::Ok();
}

}  // namespace ar3l::storage::internal

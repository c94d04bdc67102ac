#include "storage/sessions.h"

#include "storage/internal/rows.h"
#include "storage/internal/shared_connection.h"

namespace ar3l::storage {
namespace {

using internal::Connection;
using internal::Statement;

// ReadSession expects these columns, in this order.
constexpr char kSelectSession[] =
    "SELECT id, goal, config, model_version, created_unix_ms FROM sessions WHERE id = ?1";
constexpr char kSelectAllSessions[] =
    "SELECT id, goal, config, model_version, created_unix_ms FROM sessions "
    "ORDER BY created_unix_ms, id";

Session ReadSession(const Statement& stmt) {
  Session session;
  session.id = stmt.ColumnText(0);
  session.goal = stmt.ColumnText(1);
  session.config = stmt.ColumnText(2);
  session.model_version = stmt.ColumnInt64(3);
  session.created_unix_ms = stmt.ColumnInt64(4);
  return session;
}

// Children first, so no foreign key is ever left dangling, even inside the transaction.
Status DeleteSessionRows(Connection& conn, const std::string& id) {
  for (const char* sql :
       {"DELETE FROM labels WHERE session_id = ?1", "DELETE FROM queries WHERE session_id = ?1",
        "DELETE FROM frames WHERE session_id = ?1", "DELETE FROM checkpoints WHERE session_id = ?1",
        "DELETE FROM sessions WHERE id = ?1"}) {
    AR3L_ASSIGN_OR_RETURN(Statement stmt, conn.Prepare(sql));
    stmt.BindText(1, id);
    AR3L_RETURN_IF_ERROR(stmt.Run());
  }
  return Status::Ok();
}

}  // namespace

StatusOr<Session> SessionRepository::Create(const Session& session, int64_t now_ms) {
  AR3L_RETURN_IF_ERROR(internal::ValidateSession(session, shared_.options().limits));
  internal::LockedConnection conn = shared_.Lock();
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn->Prepare("INSERT INTO sessions (id, goal, config, model_version, created_unix_ms) "
                    "VALUES (?1, ?2, ?3, 0, ?4)"));
  stmt.BindText(1, session.id)
      .BindText(2, session.goal)
      .BindText(3, session.config)
      .BindInt64(4, now_ms);
  Status status = stmt.Run();
  if (status.code() == StatusCode::kAlreadyExists) {
    return AlreadyExistsError("session '" + session.id + "' already exists");
  }
  AR3L_RETURN_IF_ERROR(status);
  Session stored = session;
  stored.model_version = 0;
  stored.created_unix_ms = now_ms;
  return stored;
}

StatusOr<Session> SessionRepository::Get(const std::string& id) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_ASSIGN_OR_RETURN(Statement stmt, conn->Prepare(kSelectSession));
  stmt.BindText(1, id);
  AR3L_ASSIGN_OR_RETURN(bool found, stmt.Step());
  if (!found) return NotFoundError("session '" + id + "' not found");
  return ReadSession(stmt);
}

StatusOr<std::vector<Session>> SessionRepository::List() {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_ASSIGN_OR_RETURN(Statement stmt, conn->Prepare(kSelectAllSessions));
  std::vector<Session> sessions;
  while (true) {
    AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
    if (!has_row) return sessions;
    sessions.push_back(ReadSession(stmt));
  }
}

Status SessionRepository::Delete(const std::string& id) {
  internal::LockedConnection conn = shared_.Lock();
  internal::Transaction transaction(*conn);
  AR3L_RETURN_IF_ERROR(transaction.Begin());
  AR3L_RETURN_IF_ERROR(internal::RequireSession(*conn, id));
  AR3L_RETURN_IF_ERROR(DeleteSessionRows(*conn, id));
  return transaction.Commit();
}

Status SessionRepository::SetModelVersion(const std::string& id, int64_t model_version) {
  if (model_version < 0) return InvalidArgumentError("model_version must be >= 0");
  internal::LockedConnection conn = shared_.Lock();
  AR3L_ASSIGN_OR_RETURN(Statement stmt,
                        conn->Prepare("UPDATE sessions SET model_version = ?2 WHERE id = ?1"));
  stmt.BindText(1, id).BindInt64(2, model_version);
  AR3L_RETURN_IF_ERROR(stmt.Run());
  if (conn->changes() == 0) return NotFoundError("session '" + id + "' not found");
  return Status::Ok();
}

}  // namespace ar3l::storage

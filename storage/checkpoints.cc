#include "storage/checkpoints.h"

#include "storage/internal/rows.h"
#include "storage/internal/shared_connection.h"

namespace ar3l::storage {
namespace {

using internal::Connection;
using internal::Statement;

Status ValidateCheckpoint(const std::string& session_id, int64_t version, const std::string& blob,
                          const std::string& metrics, const StorageLimits& limits) {
  AR3L_RETURN_IF_ERROR(internal::ValidateId("session id", session_id, limits));
  if (version < 0) return InvalidArgumentError("checkpoint version must be >= 0");
  if (blob.empty()) return InvalidArgumentError("checkpoint blob must not be empty");
  AR3L_RETURN_IF_ERROR(
      internal::ValidateLength("checkpoint blob", blob, limits.max_checkpoint_bytes));
  return internal::ValidateLength("checkpoint metrics", metrics, limits.max_text_bytes);
}

// Columns: session_id, version, blob, metrics, created_unix_ms.
Checkpoint ReadCheckpoint(const Statement& stmt) {
  Checkpoint checkpoint;
  checkpoint.session_id = stmt.ColumnText(0);
  checkpoint.version = stmt.ColumnInt64(1);
  checkpoint.blob = stmt.ColumnBlob(2);
  checkpoint.metrics = stmt.ColumnText(3);
  checkpoint.created_unix_ms = stmt.ColumnInt64(4);
  return checkpoint;
}

StatusOr<std::optional<Checkpoint>> StepCheckpoint(Statement& stmt) {
  AR3L_ASSIGN_OR_RETURN(bool found, stmt.Step());
  if (!found) return std::optional<Checkpoint>();
  return std::optional<Checkpoint>(ReadCheckpoint(stmt));
}

}  // namespace

Status CheckpointRepository::Save(const std::string& session_id, int64_t version,
                                  const std::string& blob, const std::string& metrics,
                                  int64_t now_ms) {
  AR3L_RETURN_IF_ERROR(
      ValidateCheckpoint(session_id, version, blob, metrics, shared_.options().limits));
  internal::LockedConnection conn = shared_.Lock();
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn->Prepare("INSERT INTO checkpoints (session_id, version, blob, size_bytes, metrics, "
                    "created_unix_ms) VALUES (?1, ?2, ?3, ?4, ?5, ?6)"));
  stmt.BindText(1, session_id)
      .BindInt64(2, version)
      .BindBlob(3, blob)
      .BindInt64(4, static_cast<int64_t>(blob.size()))
      .BindText(5, metrics)
      .BindInt64(6, now_ms);
  Status status = stmt.Run();
  if (stmt.last_error_code() == SQLITE_CONSTRAINT_FOREIGNKEY) {
    return NotFoundError("session '" + session_id + "' not found");
  }
  if (status.code() == StatusCode::kAlreadyExists) {
    return AlreadyExistsError("session '" + session_id + "' already has checkpoint version " +
                              std::to_string(version));
  }
  return status;
}

StatusOr<Checkpoint> CheckpointRepository::LoadLatest(const std::string& session_id) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn->Prepare("SELECT session_id, version, blob, metrics, created_unix_ms "
                    "FROM checkpoints WHERE session_id = ?1 ORDER BY version DESC LIMIT 1"));
  stmt.BindText(1, session_id);
  AR3L_ASSIGN_OR_RETURN(std::optional<Checkpoint> checkpoint, StepCheckpoint(stmt));
  if (!checkpoint.has_value()) {
    return NotFoundError("no checkpoint for session '" + session_id + "'");
  }
  return std::move(*checkpoint);
}

StatusOr<Checkpoint> CheckpointRepository::Load(const std::string& session_id, int64_t version) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_ASSIGN_OR_RETURN(Statement stmt,
                        conn->Prepare("SELECT session_id, version, blob, metrics, created_unix_ms "
                                      "FROM checkpoints WHERE session_id = ?1 AND version = ?2"));
  stmt.BindText(1, session_id).BindInt64(2, version);
  AR3L_ASSIGN_OR_RETURN(std::optional<Checkpoint> checkpoint, StepCheckpoint(stmt));
  if (!checkpoint.has_value()) {
    return NotFoundError("no checkpoint version " + std::to_string(version) + " for session '" +
                         session_id + "'");
  }
  return std::move(*checkpoint);
}

StatusOr<std::vector<CheckpointInfo>> CheckpointRepository::ListVersions(
    const std::string& session_id) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_RETURN_IF_ERROR(internal::RequireSession(*conn, session_id));
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn->Prepare("SELECT version, size_bytes, metrics, created_unix_ms FROM checkpoints "
                    "WHERE session_id = ?1 ORDER BY version"));
  stmt.BindText(1, session_id);
  std::vector<CheckpointInfo> versions;
  while (true) {
    AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
    if (!has_row) return versions;
    CheckpointInfo info;
    info.version = stmt.ColumnInt64(0);
    info.size_bytes = stmt.ColumnInt64(1);
    info.metrics = stmt.ColumnText(2);
    info.created_unix_ms = stmt.ColumnInt64(3);
    versions.push_back(std::move(info));
  }
}

StatusOr<int64_t> CheckpointRepository::Prune(const std::string& session_id, int keep_newest_n) {
  if (keep_newest_n < 0) return InvalidArgumentError("keep_newest_n must be >= 0");
  internal::LockedConnection conn = shared_.Lock();
  AR3L_RETURN_IF_ERROR(internal::RequireSession(*conn, session_id));
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn->Prepare("DELETE FROM checkpoints WHERE session_id = ?1 AND version NOT IN "
                    "(SELECT version FROM checkpoints WHERE session_id = ?1 "
                    "ORDER BY version DESC LIMIT ?2)"));
  stmt.BindText(1, session_id).BindInt64(2, keep_newest_n);
  AR3L_RETURN_IF_ERROR(stmt.Run());
  return conn->changes();
}

}  // namespace ar3l::storage

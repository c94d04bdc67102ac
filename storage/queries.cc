#include "storage/queries.h"

#include <cmath>
#include <cstdint>

#include "storage/internal/rows.h"
#include "storage/internal/shared_connection.h"

namespace ar3l::storage {
namespace {

using internal::Connection;
using internal::LoadQuery;
using internal::Statement;

// A query with its goal and both frames; LoadLeasedQuery reads its row.
// clang-format off
constexpr char kSelectLeasedQuery[] =
    "SELECT " AR3L_STORAGE_QUERY_COLUMNS("q") ", s.goal, "
              AR3L_STORAGE_FRAME_COLUMNS("f1") ", "
              AR3L_STORAGE_FRAME_COLUMNS("f2") " "
    "FROM queries q "
    "JOIN sessions s ON s.id = q.session_id "
    "JOIN frames f1 ON f1.id = q.first_frame_id "
    "JOIN frames f2 ON f2.id = q.second_frame_id "
    "WHERE q.id = ?1";
// clang-format on

Status ValidateLeaseRequest(const LeaseRequest& request, int64_t now_ms,
                            const StorageLimits& limits) {
  if (request.session_id.has_value()) {
    AR3L_RETURN_IF_ERROR(internal::ValidateId("session id", *request.session_id, limits));
  }
  if (request.max_queries < 1 || request.max_queries > QueryRepository::kMaxLeaseBatch) {
    return InvalidArgumentError("max_queries must be in [1, " +
                                std::to_string(QueryRepository::kMaxLeaseBatch) + "], got " +
                                std::to_string(request.max_queries));
  }
  if (request.lease_ms < 1 || request.lease_ms > QueryRepository::kMaxLeaseMs) {
    return InvalidArgumentError("lease_ms must be in [1, " +
                                std::to_string(QueryRepository::kMaxLeaseMs) + "], got " +
                                std::to_string(request.lease_ms));
  }
  // The deadline now_ms + lease_ms must not overflow.
  if (now_ms < 0 || now_ms > INT64_MAX - QueryRepository::kMaxLeaseMs) {
    return InvalidArgumentError("now_ms out of range: " + std::to_string(now_ms));
  }
  return internal::ValidateLength("labeler_id", request.labeler_id, limits.max_id_bytes);
}

// Expired leases go back to pending with one more attempt, or to failed at the cap; then
// pending queries already at the cap (the cap may have been lowered) are failed too.
StatusOr<int64_t> ReclaimExpired(Connection& conn, int max_attempts, int64_t now_ms) {
  AR3L_ASSIGN_OR_RETURN(
      Statement expire,
      conn.Prepare("UPDATE queries SET attempts = attempts + 1, "
                   "status = CASE WHEN attempts + 1 >= ?2 THEN 'failed' ELSE 'pending' END, "
                   "lease_deadline_unix_ms = NULL, last_error = 'lease expired', "
                   "updated_unix_ms = ?1 "
                   "WHERE status = 'leased' AND lease_deadline_unix_ms <= ?1"));
  expire.BindInt64(1, now_ms).BindInt64(2, max_attempts);
  AR3L_RETURN_IF_ERROR(expire.Run());
  const int64_t expired = conn.changes();

  AR3L_ASSIGN_OR_RETURN(Statement fail_capped,
                        conn.Prepare("UPDATE queries SET status = 'failed', updated_unix_ms = ?1 "
                                     "WHERE status = 'pending' AND attempts >= ?2"));
  fail_capped.BindInt64(1, now_ms).BindInt64(2, max_attempts);
  AR3L_RETURN_IF_ERROR(fail_capped.Run());
  return expired;
}

StatusOr<std::vector<int64_t>> OldestPendingIds(Connection& conn, const LeaseRequest& request) {
  // Two statements rather than "session_id = ?1 OR ?1 IS NULL", so each uses its index.
  StatusOr<Statement> prepared =
      request.session_id.has_value()
          ? conn.Prepare(
                "SELECT id FROM queries WHERE status = 'pending' AND session_id = ?1 "
                "ORDER BY id LIMIT ?2")
          : conn.Prepare(
                "SELECT id FROM queries WHERE status = 'pending' ORDER BY id "
                "LIMIT ?2");
  if (!prepared.ok()) return prepared.status();
  Statement& stmt = *prepared;
  if (request.session_id.has_value()) stmt.BindText(1, *request.session_id);
  stmt.BindInt64(2, request.max_queries);
  std::vector<int64_t> ids;
  while (true) {
    AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
    if (!has_row) return ids;
    ids.push_back(stmt.ColumnInt64(0));
  }
}

Status MarkLeased(Connection& conn, int64_t query_id, const LeaseRequest& request, int64_t now_ms) {
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn.Prepare("UPDATE queries SET status = 'leased', lease_deadline_unix_ms = ?2, "
                   "labeler_id = ?3, updated_unix_ms = ?4 WHERE id = ?1"));
  stmt.BindInt64(1, query_id)
      .BindInt64(2, now_ms + request.lease_ms)
      .BindText(3, request.labeler_id)
      .BindInt64(4, now_ms);
  return stmt.Run();
}

StatusOr<LeasedQuery> LoadLeasedQuery(Connection& conn, int64_t query_id) {
  AR3L_ASSIGN_OR_RETURN(Statement stmt, conn.Prepare(kSelectLeasedQuery));
  stmt.BindInt64(1, query_id);
  AR3L_ASSIGN_OR_RETURN(bool found, stmt.Step());
  if (!found) return InternalError("leased query " + std::to_string(query_id) + " vanished");
  constexpr int kGoalColumn = internal::kQueryColumnCount;
  constexpr int kFirstFrameColumn = kGoalColumn + 1;
  constexpr int kSecondFrameColumn = kFirstFrameColumn + internal::kFrameColumnCount;
  LeasedQuery leased;
  AR3L_ASSIGN_OR_RETURN(leased.query, internal::ReadQueryColumns(stmt, 0));
  leased.goal = stmt.ColumnText(kGoalColumn);
  AR3L_ASSIGN_OR_RETURN(leased.first, internal::ReadFrameColumns(stmt, kFirstFrameColumn));
  AR3L_ASSIGN_OR_RETURN(leased.second, internal::ReadFrameColumns(stmt, kSecondFrameColumn));
  return leased;
}

StatusOr<QueryStatusCounts> ReadStatusCounts(Statement& stmt) {
  QueryStatusCounts counts;
  while (true) {
    AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
    if (!has_row) return counts;
    const std::string status = stmt.ColumnText(0);
    const int64_t count = stmt.ColumnInt64(1);
    if (status == "pending") counts.pending = count;
    if (status == "leased") counts.leased = count;
    if (status == "labelled") counts.labelled = count;
    if (status == "failed") counts.failed = count;
  }
}

}  // namespace

StatusOr<int64_t> QueryRepository::CreateWithFrames(const std::string& session_id,
                                                    const Frame& first, const Frame& second,
                                                    int64_t now_ms,
                                                    const QuerySelection& selection) {
  const StorageLimits& limits = shared_.options().limits;
  if (selection.strategy != "uniform" && selection.strategy != "disagreement" &&
      selection.strategy != "entropy") {
    return InvalidArgumentError("selection.strategy: '" + selection.strategy +
                                "' is not uniform, disagreement or entropy");
  }
  if (selection.score && !std::isfinite(*selection.score)) {
    return InvalidArgumentError("selection.score: not finite");
  }
  AR3L_RETURN_IF_ERROR(internal::ValidateId("session id", session_id, limits));
  AR3L_RETURN_IF_ERROR(internal::ValidateFrame("first frame", first, limits));
  AR3L_RETURN_IF_ERROR(internal::ValidateFrame("second frame", second, limits));
  internal::LockedConnection conn = shared_.Lock();
  internal::Transaction transaction(*conn);
  AR3L_RETURN_IF_ERROR(transaction.Begin());
  AR3L_ASSIGN_OR_RETURN(int64_t first_id,
                        internal::InsertFrameRow(*conn, session_id, first, now_ms));
  AR3L_ASSIGN_OR_RETURN(int64_t second_id,
                        internal::InsertFrameRow(*conn, session_id, second, now_ms));
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn->Prepare("INSERT INTO queries (session_id, first_frame_id, second_frame_id, status, "
                    "created_unix_ms, updated_unix_ms, selected_by, selection_score) "
                    "VALUES (?1, ?2, ?3, 'pending', ?4, ?4, ?5, ?6)"));
  stmt.BindText(1, session_id).BindInt64(2, first_id).BindInt64(3, second_id).BindInt64(4, now_ms);
  stmt.BindText(5, selection.strategy).BindOptionalDouble(6, selection.score);
  AR3L_RETURN_IF_ERROR(stmt.Run());
  const int64_t query_id = conn->last_insert_rowid();
  AR3L_RETURN_IF_ERROR(transaction.Commit());
  return query_id;
}

StatusOr<std::vector<LeasedQuery>> QueryRepository::Lease(const LeaseRequest& request,
                                                          int64_t now_ms) {
  AR3L_RETURN_IF_ERROR(ValidateLeaseRequest(request, now_ms, shared_.options().limits));
  internal::LockedConnection conn = shared_.Lock();
  internal::Transaction transaction(*conn);
  AR3L_RETURN_IF_ERROR(transaction.Begin());
  if (request.session_id.has_value()) {
    AR3L_RETURN_IF_ERROR(internal::RequireSession(*conn, *request.session_id));
  }
  AR3L_RETURN_IF_ERROR(
      ReclaimExpired(*conn, shared_.options().max_query_attempts, now_ms).status());
  AR3L_ASSIGN_OR_RETURN(std::vector<int64_t> ids, OldestPendingIds(*conn, request));
  std::vector<LeasedQuery> leased;
  leased.reserve(ids.size());
  for (int64_t id : ids) {
    AR3L_RETURN_IF_ERROR(MarkLeased(*conn, id, request, now_ms));
    AR3L_ASSIGN_OR_RETURN(LeasedQuery query, LoadLeasedQuery(*conn, id));
    leased.push_back(std::move(query));
  }
  AR3L_RETURN_IF_ERROR(transaction.Commit());
  return leased;
}

StatusOr<int64_t> QueryRepository::ReclaimExpiredLeases(int64_t now_ms) {
  internal::LockedConnection conn = shared_.Lock();
  internal::Transaction transaction(*conn);
  AR3L_RETURN_IF_ERROR(transaction.Begin());
  AR3L_ASSIGN_OR_RETURN(int64_t expired,
                        ReclaimExpired(*conn, shared_.options().max_query_attempts, now_ms));
  AR3L_RETURN_IF_ERROR(transaction.Commit());
  return expired;
}

StatusOr<Query> QueryRepository::Fail(int64_t query_id, const std::string& reason, int64_t now_ms,
                                      bool count_attempt) {
  AR3L_RETURN_IF_ERROR(
      internal::ValidateLength("failure reason", reason, shared_.options().limits.max_text_bytes));
  internal::LockedConnection conn = shared_.Lock();
  internal::Transaction transaction(*conn);
  AR3L_RETURN_IF_ERROR(transaction.Begin());
  AR3L_ASSIGN_OR_RETURN(Query query, LoadQuery(*conn, query_id));
  if (query.status == QueryStatus::kLabelled || query.status == QueryStatus::kFailed) {
    return FailedPreconditionError("query " + std::to_string(query_id) + " is already " +
                                   QueryStatusName(query.status));
  }
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn->Prepare("UPDATE queries SET attempts = attempts + ?5, "
                    "status = CASE WHEN attempts + ?5 >= ?2 THEN 'failed' ELSE 'pending' END, "
                    "lease_deadline_unix_ms = NULL, last_error = ?3, updated_unix_ms = ?4 "
                    "WHERE id = ?1"));
  stmt.BindInt64(1, query_id)
      .BindInt64(5, count_attempt ? 1 : 0)
      .BindInt64(2, shared_.options().max_query_attempts)
      .BindText(3, reason)
      .BindInt64(4, now_ms);
  AR3L_RETURN_IF_ERROR(stmt.Run());
  AR3L_ASSIGN_OR_RETURN(Query updated, LoadQuery(*conn, query_id));
  AR3L_RETURN_IF_ERROR(transaction.Commit());
  return updated;
}

StatusOr<Query> QueryRepository::Get(int64_t query_id) {
  internal::LockedConnection conn = shared_.Lock();
  return LoadQuery(*conn, query_id);
}

StatusOr<QueryStatusCounts> QueryRepository::CountByStatus(const std::string& session_id) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_RETURN_IF_ERROR(internal::RequireSession(*conn, session_id));
  AR3L_ASSIGN_OR_RETURN(Statement stmt,
                        conn->Prepare("SELECT status, count(*) FROM queries WHERE session_id = ?1 "
                                      "GROUP BY status"));
  stmt.BindText(1, session_id);
  return ReadStatusCounts(stmt);
}

StatusOr<QueryStatusCounts> QueryRepository::CountAllByStatus() {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_ASSIGN_OR_RETURN(Statement stmt,
                        conn->Prepare("SELECT status, count(*) FROM queries GROUP BY status"));
  return ReadStatusCounts(stmt);
}

}  // namespace ar3l::storage

namespace ar3l::storage {

StatusOr<std::vector<Query>> QueryRepository::ListForSession(const std::string& session_id,
                                                             const QueryListFilter& filter) {
  if (filter.limit < 1 || filter.limit > kMaxListLimit) {
    return InvalidArgumentError("limit must be in [1, " + std::to_string(kMaxListLimit) +
                                "], got " + std::to_string(filter.limit));
  }
  internal::LockedConnection conn = shared_.Lock();
  AR3L_RETURN_IF_ERROR(internal::RequireSession(*conn, session_id));
  // A label filter matches the query's own label or an overrule of it.
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn->Prepare("SELECT " AR3L_STORAGE_QUERY_COLUMNS(
          "q") " FROM queries q "
               "WHERE q.session_id = ?1 AND (?2 IS NULL OR q.status = ?2) "
               "AND (?3 IS NULL OR q.id < ?3) "
               "AND ((?4 IS NULL AND ?5 IS NULL) OR EXISTS ("
               "  SELECT 1 FROM labels l LEFT JOIN labels o ON o.id = l.overrules_label_id "
               "  WHERE (l.query_id = q.id OR o.query_id = q.id) "
               "  AND (?4 IS NULL OR l.label = ?4) AND (?5 IS NULL OR l.source_backend = ?5))) "
               "ORDER BY q.id DESC LIMIT ?6"));
  stmt.BindText(1, session_id);
  if (filter.status) {
    stmt.BindText(2, QueryStatusName(*filter.status));
  } else {
    stmt.BindNull(2);
  }
  stmt.BindOptionalInt64(3, filter.before_id);
  stmt.BindOptionalInt64(
      4, filter.label ? std::optional<int64_t>(*filter.label) : std::optional<int64_t>());
  if (filter.source) {
    stmt.BindText(5, *filter.source);
  } else {
    stmt.BindNull(5);
  }
  stmt.BindInt64(6, filter.limit);
  std::vector<Query> queries;
  while (true) {
    AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
    if (!has_row) return queries;
    AR3L_ASSIGN_OR_RETURN(Query query, internal::ReadQueryColumns(stmt, 0));
    queries.push_back(std::move(query));
  }
}

}  // namespace ar3l::storage

#include "storage/internal/rows.h"

#include <cmath>

namespace ar3l::storage::internal {
namespace {

// Frame sides are bounded so width * height * 3 can never overflow.
constexpr int kMaxFrameSide = 1 << 16;

bool IsKnownEncoding(ImageEncoding encoding) {
  return encoding == ImageEncoding::kPng || encoding == ImageEncoding::kJpeg ||
         encoding == ImageEncoding::kRaw;
}

StatusOr<ImageEncoding> ParseEncoding(const std::string& name) {
  if (name == "png") return ImageEncoding::kPng;
  if (name == "jpeg") return ImageEncoding::kJpeg;
  if (name == "raw") return ImageEncoding::kRaw;
  return DataLossError("frames.encoding holds unknown value '" + name + "'");
}

StatusOr<QueryStatus> ParseQueryStatus(const std::string& name) {
  if (name == "pending") return QueryStatus::kPending;
  if (name == "leased") return QueryStatus::kLeased;
  if (name == "labelled") return QueryStatus::kLabelled;
  if (name == "failed") return QueryStatus::kFailed;
  return DataLossError("queries.status holds unknown value '" + name + "'");
}

Status ValidateFrameSize(std::string_view what, const Frame& frame) {
  if (frame.width < 0 || frame.height < 0 || frame.width > kMaxFrameSide ||
      frame.height > kMaxFrameSide) {
    return InvalidArgumentError(std::string(what) + ": width and height must be in [0, " +
                                std::to_string(kMaxFrameSide) + "], got " +
                                std::to_string(frame.width) + "x" + std::to_string(frame.height));
  }
  if (frame.encoding != ImageEncoding::kRaw) return Status::Ok();
  const int64_t expected = int64_t{frame.width} * frame.height * 3;
  if (expected == 0 || static_cast<int64_t>(frame.data.size()) != expected) {
    return InvalidArgumentError(std::string(what) + ": raw frame has " +
                                std::to_string(frame.data.size()) + " bytes, expected " +
                                std::to_string(expected) + " (" + std::to_string(frame.width) +
                                "x" + std::to_string(frame.height) + "x3)");
  }
  return Status::Ok();
}

}  // namespace

Status ValidateLength(std::string_view what, const std::string& value, size_t max_bytes) {
  if (value.size() <= max_bytes) return Status::Ok();
  return InvalidArgumentError(std::string(what) + " is " + std::to_string(value.size()) +
                              " bytes, the limit is " + std::to_string(max_bytes));
}

Status ValidateId(std::string_view what, const std::string& value, const StorageLimits& limits) {
  if (value.empty()) return InvalidArgumentError(std::string(what) + " must not be empty");
  return ValidateLength(what, value, limits.max_id_bytes);
}

Status ValidateSession(const Session& session, const StorageLimits& limits) {
  AR3L_RETURN_IF_ERROR(ValidateId("session id", session.id, limits));
  if (session.goal.empty()) return InvalidArgumentError("session goal must not be empty");
  AR3L_RETURN_IF_ERROR(ValidateLength("session goal", session.goal, limits.max_text_bytes));
  return ValidateLength("session config", session.config, limits.max_text_bytes);
}

Status ValidateFrame(std::string_view what, const Frame& frame, const StorageLimits& limits) {
  const std::string prefix(what);
  AR3L_RETURN_IF_ERROR(ValidateLength(prefix + " env_id", frame.env_id, limits.max_id_bytes));
  AR3L_RETURN_IF_ERROR(
      ValidateLength(prefix + " episode_id", frame.episode_id, limits.max_id_bytes));
  if (frame.step < 0) return InvalidArgumentError(prefix + ": step must be >= 0");
  if (!IsKnownEncoding(frame.encoding)) {
    return InvalidArgumentError(prefix + ": unknown encoding " +
                                std::to_string(static_cast<int>(frame.encoding)));
  }
  if (frame.data.empty()) return InvalidArgumentError(prefix + ": image data is empty");
  AR3L_RETURN_IF_ERROR(ValidateLength(prefix + " data", frame.data, limits.max_frame_bytes));
  AR3L_RETURN_IF_ERROR(ValidateFrameSize(prefix, frame));
  // SQLite would silently store NaN as NULL.
  if (frame.ground_truth.has_value() && !std::isfinite(*frame.ground_truth)) {
    return InvalidArgumentError(prefix + ": ground_truth must be finite");
  }
  return Status::Ok();
}

Status ValidateLabelRecord(const LabelRecord& record, const StorageLimits& limits) {
  if (record.label < -1 || record.label > 1) {
    return InvalidArgumentError("label: must be -1, 0 or 1, got " + std::to_string(record.label));
  }
  AR3L_RETURN_IF_ERROR(
      ValidateLength("label source_backend", record.source_backend, limits.max_id_bytes));
  AR3L_RETURN_IF_ERROR(ValidateLength("label model", record.model, limits.max_id_bytes));
  AR3L_RETURN_IF_ERROR(
      ValidateLength("label prompt_style", record.prompt_style, limits.max_id_bytes));
  AR3L_RETURN_IF_ERROR(
      ValidateLength("label raw_answer", record.raw_answer, limits.max_text_bytes));
  if (record.latency_ms < 0 || record.input_tokens < 0 || record.output_tokens < 0) {
    return InvalidArgumentError("label latency_ms, input_tokens and output_tokens must be >= 0");
  }
  return Status::Ok();
}

Status RequireSession(Connection& conn, const std::string& session_id) {
  AR3L_ASSIGN_OR_RETURN(Statement stmt, conn.Prepare("SELECT 1 FROM sessions WHERE id = ?1"));
  stmt.BindText(1, session_id);
  AR3L_ASSIGN_OR_RETURN(bool found, stmt.Step());
  if (!found) return NotFoundError("session '" + session_id + "' not found");
  return Status::Ok();
}

StatusOr<int64_t> InsertFrameRow(Connection& conn, const std::string& session_id,
                                 const Frame& frame, int64_t now_ms) {
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn.Prepare("INSERT INTO frames (session_id, env_id, episode_id, step, encoding, width, "
                   "height, data, size_bytes, ground_truth, created_unix_ms) "
                   "VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)"));
  stmt.BindText(1, session_id)
      .BindText(2, frame.env_id)
      .BindText(3, frame.episode_id)
      .BindInt64(4, frame.step)
      .BindText(5, ImageEncodingName(frame.encoding))
      .BindInt64(6, frame.width)
      .BindInt64(7, frame.height)
      .BindBlob(8, frame.data)
      .BindInt64(9, static_cast<int64_t>(frame.data.size()))
      .BindOptionalDouble(10, frame.ground_truth)
      .BindInt64(11, now_ms);
  Status status = stmt.Run();
  if (stmt.last_error_code() == SQLITE_CONSTRAINT_FOREIGNKEY) {
    return NotFoundError("session '" + session_id + "' not found");
  }
  AR3L_RETURN_IF_ERROR(status);
  return conn.last_insert_rowid();
}

StatusOr<StoredFrame> LoadFrame(Connection& conn, int64_t frame_id) {
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn.Prepare("SELECT " AR3L_STORAGE_FRAME_COLUMNS("f") " FROM frames f WHERE f.id = ?1"));
  stmt.BindInt64(1, frame_id);
  AR3L_ASSIGN_OR_RETURN(bool found, stmt.Step());
  if (!found) return NotFoundError("frame " + std::to_string(frame_id) + " not found");
  return ReadFrameColumns(stmt, 0);
}

StatusOr<Query> LoadQuery(Connection& conn, int64_t query_id) {
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn.Prepare("SELECT " AR3L_STORAGE_QUERY_COLUMNS("q") " FROM queries q WHERE q.id = ?1"));
  stmt.BindInt64(1, query_id);
  AR3L_ASSIGN_OR_RETURN(bool found, stmt.Step());
  if (!found) return NotFoundError("query " + std::to_string(query_id) + " not found");
  return ReadQueryColumns(stmt, 0);
}

StatusOr<StoredLabel> LoadLabel(Connection& conn, int64_t label_id) {
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn.Prepare("SELECT " AR3L_STORAGE_LABEL_COLUMNS("l") " FROM labels l WHERE l.id = ?1"));
  stmt.BindInt64(1, label_id);
  AR3L_ASSIGN_OR_RETURN(bool found, stmt.Step());
  if (!found) return NotFoundError("label " + std::to_string(label_id) + " not found");
  return ReadLabelColumns(stmt, 0);
}

StatusOr<StoredFrame> ReadFrameColumns(const Statement& stmt, int first_column) {
  const int c = first_column;
  StoredFrame stored;
  stored.id = stmt.ColumnInt64(c);
  stored.session_id = stmt.ColumnText(c + 1);
  stored.frame.env_id = stmt.ColumnText(c + 2);
  stored.frame.episode_id = stmt.ColumnText(c + 3);
  stored.frame.step = stmt.ColumnInt64(c + 4);
  AR3L_ASSIGN_OR_RETURN(stored.frame.encoding, ParseEncoding(stmt.ColumnText(c + 5)));
  stored.frame.width = static_cast<int>(stmt.ColumnInt64(c + 6));
  stored.frame.height = static_cast<int>(stmt.ColumnInt64(c + 7));
  stored.frame.data = stmt.ColumnBlob(c + 8);
  stored.size_bytes = stmt.ColumnInt64(c + 9);
  stored.frame.ground_truth = stmt.ColumnOptionalDouble(c + 10);
  stored.created_unix_ms = stmt.ColumnInt64(c + 11);
  return stored;
}

StatusOr<Query> ReadQueryColumns(const Statement& stmt, int first_column) {
  const int c = first_column;
  Query query;
  query.id = stmt.ColumnInt64(c);
  query.session_id = stmt.ColumnText(c + 1);
  query.first_frame_id = stmt.ColumnInt64(c + 2);
  query.second_frame_id = stmt.ColumnInt64(c + 3);
  AR3L_ASSIGN_OR_RETURN(query.status, ParseQueryStatus(stmt.ColumnText(c + 4)));
  query.lease_deadline_unix_ms = stmt.ColumnOptionalInt64(c + 5);
  query.labeler_id = stmt.ColumnText(c + 6);
  query.attempts = static_cast<int>(stmt.ColumnInt64(c + 7));
  query.last_error = stmt.ColumnText(c + 8);
  query.created_unix_ms = stmt.ColumnInt64(c + 9);
  query.updated_unix_ms = stmt.ColumnInt64(c + 10);
  query.selection.strategy = stmt.ColumnText(c + 11);
  query.selection.score = stmt.ColumnOptionalDouble(c + 12);
  return query;
}

StoredLabel ReadLabelColumns(const Statement& stmt, int first_column) {
  const int c = first_column;
  StoredLabel label;
  label.id = stmt.ColumnInt64(c);
  label.query_id = stmt.ColumnOptionalInt64(c + 1);
  label.session_id = stmt.ColumnText(c + 2);
  label.first_frame_id = stmt.ColumnInt64(c + 3);
  label.second_frame_id = stmt.ColumnInt64(c + 4);
  label.record.label = static_cast<int>(stmt.ColumnInt64(c + 5));
  label.record.source_backend = stmt.ColumnText(c + 6);
  label.record.model = stmt.ColumnText(c + 7);
  label.record.prompt_style = stmt.ColumnText(c + 8);
  label.record.raw_answer = stmt.ColumnText(c + 9);
  label.record.latency_ms = stmt.ColumnInt64(c + 10);
  label.record.input_tokens = stmt.ColumnInt64(c + 11);
  label.record.output_tokens = stmt.ColumnInt64(c + 12);
  label.created_unix_ms = stmt.ColumnInt64(c + 13);
  label.overrules_label_id = stmt.ColumnOptionalInt64(c + 14);
  return label;
}

}  // namespace ar3l::storage::internal

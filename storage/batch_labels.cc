#include "storage/batch_labels.h"

#include "storage/internal/rows.h"
#include "storage/internal/shared_connection.h"

namespace ar3l::storage {
namespace {

using internal::Statement;

// In the order ReadRow expects.
constexpr char kColumns[] =
    "job, item_key, ordinal, task, first_ref, second_ref, truth, status, label, error, "
    "raw_answers, backend, model, prompt_style, settings, latency_ms, input_tokens, "
    "output_tokens, attempts, cached, created_unix_ms";

StatusOr<BatchItemStatus> ParseStatus(const std::string& name) {
  if (name == "labelled") return BatchItemStatus::kLabelled;
  if (name == "invalid") return BatchItemStatus::kInvalid;
  if (name == "failed") return BatchItemStatus::kFailed;
  return DataLossError("batch_labels.status holds unknown value '" + name + "'");
}

bool IsLabelValue(const std::optional<int>& value) {
  return !value || *value == -1 || *value == 0 || *value == 1;
}

Status ValidateKey(const std::string& job, const std::string& item_key,
                   const StorageLimits& limits) {
  if (job.empty()) return InvalidArgumentError("batch job name must not be empty");
  if (item_key.empty()) return InvalidArgumentError("batch item key must not be empty");
  AR3L_RETURN_IF_ERROR(internal::ValidateLength("batch job name", job, limits.max_text_bytes));
  return internal::ValidateLength("batch item key", item_key, limits.max_text_bytes);
}

Status ValidateRow(const BatchLabelRow& row, const StorageLimits& limits) {
  AR3L_RETURN_IF_ERROR(ValidateKey(row.job, row.item_key, limits));
  if (!IsLabelValue(row.truth)) return InvalidArgumentError("batch truth must be -1, 0 or 1");
  if (!IsLabelValue(row.label)) return InvalidArgumentError("batch label must be -1, 0 or 1");
  if (row.label.has_value() != (row.status == BatchItemStatus::kLabelled)) {
    return InvalidArgumentError("a batch row has a label exactly when its status is labelled");
  }
  if (row.latency_ms < 0 || row.input_tokens < 0 || row.output_tokens < 0 || row.attempts < 0) {
    return InvalidArgumentError("batch latency, token and attempt counts must be >= 0");
  }
  for (const auto& [what, value] :
       {std::pair{"batch task", &row.task}, std::pair{"batch first ref", &row.first_ref},
        std::pair{"batch second ref", &row.second_ref}, std::pair{"batch error", &row.error},
        std::pair{"batch raw answers", &row.raw_answers}}) {
    AR3L_RETURN_IF_ERROR(internal::ValidateLength(what, *value, limits.max_text_bytes));
  }
  for (const auto& [what, value] :
       {std::pair{"batch backend", &row.backend}, std::pair{"batch model", &row.model},
        std::pair{"batch prompt style", &row.prompt_style},
        std::pair{"batch settings", &row.settings}}) {
    AR3L_RETURN_IF_ERROR(internal::ValidateLength(what, *value, limits.max_id_bytes));
  }
  return Status::Ok();
}

std::optional<int> OptionalInt(const Statement& stmt, int column) {
  std::optional<int64_t> value = stmt.ColumnOptionalInt64(column);
  if (!value) return std::nullopt;
  return static_cast<int>(*value);
}

std::optional<int64_t> Widen(const std::optional<int>& value) {
  if (!value) return std::nullopt;
  return int64_t{*value};
}

StatusOr<BatchLabelRow> ReadRow(const Statement& stmt) {
  BatchLabelRow row;
  row.job = stmt.ColumnText(0);
  row.item_key = stmt.ColumnText(1);
  row.ordinal = stmt.ColumnInt64(2);
  row.task = stmt.ColumnText(3);
  row.first_ref = stmt.ColumnText(4);
  row.second_ref = stmt.ColumnText(5);
  row.truth = OptionalInt(stmt, 6);
  AR3L_ASSIGN_OR_RETURN(row.status, ParseStatus(stmt.ColumnText(7)));
  row.label = OptionalInt(stmt, 8);
  row.error = stmt.ColumnText(9);
  row.raw_answers = stmt.ColumnText(10);
  row.backend = stmt.ColumnText(11);
  row.model = stmt.ColumnText(12);
  row.prompt_style = stmt.ColumnText(13);
  row.settings = stmt.ColumnText(14);
  row.latency_ms = stmt.ColumnInt64(15);
  row.input_tokens = stmt.ColumnInt64(16);
  row.output_tokens = stmt.ColumnInt64(17);
  row.attempts = stmt.ColumnInt64(18);
  row.cached = stmt.ColumnInt64(19) != 0;
  row.created_unix_ms = stmt.ColumnInt64(20);
  return row;
}

}  // namespace

const char* BatchItemStatusName(BatchItemStatus status) {
  switch (status) {
    case BatchItemStatus::kLabelled: return "labelled";
    case BatchItemStatus::kInvalid: return "invalid";
    case BatchItemStatus::kFailed: return "failed";
  }
  return "unknown";
}

Status BatchLabelRepository::Put(const BatchLabelRow& row, int64_t now_ms) {
  AR3L_RETURN_IF_ERROR(ValidateRow(row, shared_.options().limits));
  internal::LockedConnection conn = shared_.Lock();
  // An upsert, not INSERT OR REPLACE: REPLACE deletes the old row first, which would cascade
  // to the item's push records.
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn->Prepare(std::string("INSERT INTO batch_labels (") + kColumns +
                    ") VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, "
                    "?16, ?17, ?18, ?19, ?20, ?21) ON CONFLICT (job, item_key) DO UPDATE SET "
                    "ordinal = excluded.ordinal, task = excluded.task, "
                    "first_ref = excluded.first_ref, second_ref = excluded.second_ref, "
                    "truth = excluded.truth, status = excluded.status, label = excluded.label, "
                    "error = excluded.error, raw_answers = excluded.raw_answers, "
                    "backend = excluded.backend, model = excluded.model, "
                    "prompt_style = excluded.prompt_style, settings = excluded.settings, "
                    "latency_ms = excluded.latency_ms, "
                    "input_tokens = excluded.input_tokens, "
                    "output_tokens = excluded.output_tokens, attempts = excluded.attempts, "
                    "cached = excluded.cached, created_unix_ms = excluded.created_unix_ms"));
  stmt.BindText(1, row.job)
      .BindText(2, row.item_key)
      .BindInt64(3, row.ordinal)
      .BindText(4, row.task)
      .BindText(5, row.first_ref)
      .BindText(6, row.second_ref)
      .BindOptionalInt64(7, Widen(row.truth))
      .BindText(8, BatchItemStatusName(row.status))
      .BindOptionalInt64(9, Widen(row.label))
      .BindText(10, row.error)
      .BindText(11, row.raw_answers)
      .BindText(12, row.backend)
      .BindText(13, row.model)
      .BindText(14, row.prompt_style)
      .BindText(15, row.settings)
      .BindInt64(16, row.latency_ms)
      .BindInt64(17, row.input_tokens)
      .BindInt64(18, row.output_tokens)
      .BindInt64(19, row.attempts)
      .BindInt64(20, row.cached ? 1 : 0)
      .BindInt64(21, now_ms);
  return stmt.Run();
}

StatusOr<std::optional<BatchLabelRow>> BatchLabelRepository::Get(const std::string& job,
                                                                 const std::string& item_key) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_ASSIGN_OR_RETURN(Statement stmt,
                        conn->Prepare(std::string("SELECT ") + kColumns +
                                      " FROM batch_labels WHERE job = ?1 AND item_key = ?2"));
  stmt.BindText(1, job).BindText(2, item_key);
  AR3L_ASSIGN_OR_RETURN(bool found, stmt.Step());
  if (!found) return std::optional<BatchLabelRow>();
  AR3L_ASSIGN_OR_RETURN(BatchLabelRow row, ReadRow(stmt));
  return std::optional<BatchLabelRow>(std::move(row));
}

StatusOr<std::vector<BatchLabelRow>> BatchLabelRepository::List(const std::string& job) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn->Prepare(std::string("SELECT ") + kColumns +
                    " FROM batch_labels WHERE job = ?1 ORDER BY ordinal, item_key"));
  stmt.BindText(1, job);
  std::vector<BatchLabelRow> rows;
  while (true) {
    AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
    if (!has_row) break;
    AR3L_ASSIGN_OR_RETURN(BatchLabelRow row, ReadRow(stmt));
    rows.push_back(std::move(row));
  }
  return rows;
}

StatusOr<std::unordered_map<std::string, BatchItemState>> BatchLabelRepository::States(
    const std::string& job) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn->Prepare("SELECT item_key, status, settings FROM batch_labels WHERE job = ?1"));
  stmt.BindText(1, job);
  std::unordered_map<std::string, BatchItemState> states;
  while (true) {
    AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
    if (!has_row) break;
    BatchItemState state;
    AR3L_ASSIGN_OR_RETURN(state.status, ParseStatus(stmt.ColumnText(1)));
    state.settings = stmt.ColumnText(2);
    states.emplace(stmt.ColumnText(0), std::move(state));
  }
  return states;
}

StatusOr<BatchStatusCounts> BatchLabelRepository::Count(const std::string& job) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn->Prepare("SELECT status, count(*) FROM batch_labels WHERE job = ?1 GROUP BY status"));
  stmt.BindText(1, job);
  BatchStatusCounts counts;
  while (true) {
    AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
    if (!has_row) break;
    AR3L_ASSIGN_OR_RETURN(BatchItemStatus status, ParseStatus(stmt.ColumnText(0)));
    const int64_t count = stmt.ColumnInt64(1);
    switch (status) {
      case BatchItemStatus::kLabelled: counts.labelled = count; break;
      case BatchItemStatus::kInvalid: counts.invalid = count; break;
      case BatchItemStatus::kFailed: counts.failed = count; break;
    }
  }
  return counts;
}

Status BatchLabelRepository::MarkPushed(const std::string& job,
                                        const std::vector<BatchPush>& pushes,
                                        const std::string& destination, int64_t now_ms) {
  const StorageLimits& limits = shared_.options().limits;
  if (destination.empty()) return InvalidArgumentError("push destination must not be empty");
  AR3L_RETURN_IF_ERROR(
      internal::ValidateLength("push destination", destination, limits.max_text_bytes));
  for (const BatchPush& push : pushes)
    AR3L_RETURN_IF_ERROR(ValidateKey(job, push.item_key, limits));
  if (pushes.empty()) return Status::Ok();
  internal::LockedConnection conn = shared_.Lock();
  internal::Transaction transaction(*conn);
  AR3L_RETURN_IF_ERROR(transaction.Begin());
  for (const BatchPush& push : pushes) {
    AR3L_ASSIGN_OR_RETURN(
        Statement stmt,
        conn->Prepare("INSERT INTO batch_pushes (job, item_key, destination, label_id, "
                      "pushed_unix_ms) VALUES (?1, ?2, ?3, ?4, ?5) "
                      "ON CONFLICT (job, item_key, destination) DO UPDATE SET "
                      "label_id = excluded.label_id, pushed_unix_ms = excluded.pushed_unix_ms"));
    stmt.BindText(1, job)
        .BindText(2, push.item_key)
        .BindText(3, destination)
        .BindInt64(4, push.label_id)
        .BindInt64(5, now_ms);
    Status status = stmt.Run();
    if (stmt.last_error_code() == SQLITE_CONSTRAINT_FOREIGNKEY) {
      return NotFoundError("batch job '" + job + "' has no item '" + push.item_key + "'");
    }
    AR3L_RETURN_IF_ERROR(status);
  }
  return transaction.Commit();
}

StatusOr<std::unordered_set<std::string>> BatchLabelRepository::PushedKeys(
    const std::string& job, const std::string& destination) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn->Prepare("SELECT item_key FROM batch_pushes WHERE job = ?1 AND destination = ?2"));
  stmt.BindText(1, job).BindText(2, destination);
  std::unordered_set<std::string> keys;
  while (true) {
    AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
    if (!has_row) break;
    keys.insert(stmt.ColumnText(0));
  }
  return keys;
}

}  // namespace ar3l::storage

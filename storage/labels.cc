#include "storage/labels.h"

#include "storage/internal/rows.h"
#include "storage/internal/shared_connection.h"

namespace ar3l::storage {
namespace {

using internal::Connection;
using internal::Statement;

// A page of a session's labels with both frames; ReadLabelledPair reads its rows.
// clang-format off
constexpr char kListLabelledPairs[] =
    "SELECT " AR3L_STORAGE_LABEL_COLUMNS("l") ", "
              AR3L_STORAGE_FRAME_COLUMNS("f1") ", "
              AR3L_STORAGE_FRAME_COLUMNS("f2") " "
    "FROM labels l "
    "JOIN frames f1 ON f1.id = l.first_frame_id "
    "JOIN frames f2 ON f2.id = l.second_frame_id "
    "WHERE l.session_id = ?1 AND l.id > ?2 ORDER BY l.id LIMIT ?3";
// clang-format on

struct LabelTarget {
  std::optional<int64_t> query_id;
  std::string session_id;
  int64_t first_frame_id = 0;
  int64_t second_frame_id = 0;
};

LabelOutcome Outcome(LabelOutcome::Kind kind, int64_t label_id, std::string reason = "") {
  LabelOutcome outcome;
  outcome.kind = kind;
  outcome.label_id = label_id;
  outcome.reason = std::move(reason);
  return outcome;
}

// Problems with the item itself become a kRejected outcome; anything else (I/O, disk full,
// busy) is a storage failure that aborts the batch.
bool IsItemProblem(const Status& status) {
  switch (status.code()) {
    case StatusCode::kInvalidArgument:
    case StatusCode::kNotFound:
    case StatusCode::kAlreadyExists:
    case StatusCode::kFailedPrecondition: return true;
    default: return false;
  }
}

StatusOr<int64_t> InsertLabelRow(Connection& conn, const LabelTarget& target,
                                 const LabelRecord& record, int64_t now_ms,
                                 std::optional<int64_t> overrules_label_id = std::nullopt) {
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn.Prepare("INSERT INTO labels (query_id, session_id, first_frame_id, second_frame_id, "
                   "label, source_backend, model, prompt_style, raw_answer, latency_ms, "
                   "input_tokens, output_tokens, created_unix_ms, overrules_label_id) "
                   "VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)"));
  stmt.BindOptionalInt64(1, target.query_id)
      .BindText(2, target.session_id)
      .BindInt64(3, target.first_frame_id)
      .BindInt64(4, target.second_frame_id)
      .BindInt64(5, record.label)
      .BindText(6, record.source_backend)
      .BindText(7, record.model)
      .BindText(8, record.prompt_style)
      .BindText(9, record.raw_answer)
      .BindInt64(10, record.latency_ms)
      .BindInt64(11, record.input_tokens)
      .BindInt64(12, record.output_tokens)
      .BindInt64(13, now_ms)
      .BindOptionalInt64(14, overrules_label_id);
  AR3L_RETURN_IF_ERROR(stmt.Run());
  return conn.last_insert_rowid();
}

StatusOr<LabelTarget> LoadQueryTarget(Connection& conn, int64_t query_id) {
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn.Prepare("SELECT session_id, first_frame_id, second_frame_id FROM queries "
                   "WHERE id = ?1"));
  stmt.BindInt64(1, query_id);
  AR3L_ASSIGN_OR_RETURN(bool found, stmt.Step());
  if (!found) return NotFoundError("unknown query id " + std::to_string(query_id));
  LabelTarget target;
  target.query_id = query_id;
  target.session_id = stmt.ColumnText(0);
  target.first_frame_id = stmt.ColumnInt64(1);
  target.second_frame_id = stmt.ColumnInt64(2);
  return target;
}

// The id of the label the query already has, or nullopt.
StatusOr<std::optional<int64_t>> ExistingLabelId(Connection& conn, int64_t query_id) {
  AR3L_ASSIGN_OR_RETURN(Statement stmt, conn.Prepare("SELECT id FROM labels WHERE query_id = ?1"));
  stmt.BindInt64(1, query_id);
  AR3L_ASSIGN_OR_RETURN(bool found, stmt.Step());
  if (!found) return std::optional<int64_t>();
  return std::optional<int64_t>(stmt.ColumnInt64(0));
}

Status MarkLabelled(Connection& conn, int64_t query_id, int64_t now_ms) {
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn.Prepare("UPDATE queries SET status = 'labelled', lease_deadline_unix_ms = NULL, "
                   "updated_unix_ms = ?2 WHERE id = ?1"));
  stmt.BindInt64(1, query_id).BindInt64(2, now_ms);
  return stmt.Run();
}

// Item problems come back as errors; IngestInSavepoint turns them into kRejected.
StatusOr<LabelOutcome> IngestItem(Connection& conn, const QueryLabel& item,
                                  const StorageLimits& limits, int64_t now_ms) {
  AR3L_RETURN_IF_ERROR(internal::ValidateLabelRecord(item.record, limits));
  AR3L_ASSIGN_OR_RETURN(LabelTarget target, LoadQueryTarget(conn, item.query_id));
  AR3L_ASSIGN_OR_RETURN(std::optional<int64_t> existing, ExistingLabelId(conn, item.query_id));
  if (existing.has_value()) {
    LabelOutcome duplicate = Outcome(LabelOutcome::Kind::kDuplicate, *existing);
    duplicate.session_id = target.session_id;
    return duplicate;
  }
  AR3L_ASSIGN_OR_RETURN(int64_t label_id, InsertLabelRow(conn, target, item.record, now_ms));
  AR3L_RETURN_IF_ERROR(MarkLabelled(conn, item.query_id, now_ms));
  LabelOutcome accepted = Outcome(LabelOutcome::Kind::kAccepted, label_id);
  accepted.session_id = target.session_id;
  return accepted;
}

// An inline pair by reference, so InsertInline does not copy its frames.
struct InlineLabelView {
  const std::string& session_id;
  const Frame& first;
  const Frame& second;
  const LabelRecord& record;
};

StatusOr<LabelOutcome> IngestItem(Connection& conn, const InlineLabelView& item,
                                  const StorageLimits& limits, int64_t now_ms) {
  AR3L_RETURN_IF_ERROR(internal::ValidateLabelRecord(item.record, limits));
  AR3L_RETURN_IF_ERROR(internal::ValidateId("session id", item.session_id, limits));
  AR3L_RETURN_IF_ERROR(internal::ValidateFrame("first frame", item.first, limits));
  AR3L_RETURN_IF_ERROR(internal::ValidateFrame("second frame", item.second, limits));
  LabelTarget target;
  target.session_id = item.session_id;
  AR3L_ASSIGN_OR_RETURN(target.first_frame_id,
                        internal::InsertFrameRow(conn, item.session_id, item.first, now_ms));
  AR3L_ASSIGN_OR_RETURN(target.second_frame_id,
                        internal::InsertFrameRow(conn, item.session_id, item.second, now_ms));
  AR3L_ASSIGN_OR_RETURN(int64_t label_id, InsertLabelRow(conn, target, item.record, now_ms));
  LabelOutcome accepted = Outcome(LabelOutcome::Kind::kAccepted, label_id);
  accepted.session_id = item.session_id;
  return accepted;
}

StatusOr<LabelOutcome> IngestItem(Connection& conn, const InlineLabel& item,
                                  const StorageLimits& limits, int64_t now_ms) {
  return IngestItem(conn, InlineLabelView{item.session_id, item.first, item.second, item.record},
                    limits, now_ms);
}

StatusOr<LabelOutcome> IngestItem(Connection& conn, const LabelSubmission& item,
                                  const StorageLimits& limits, int64_t now_ms) {
  return std::visit([&](const auto& target) { return IngestItem(conn, target, limits, now_ms); },
                    item);
}

// The session a rejected item was meant for, when it can be told (for its statistics).
std::string SessionOfRejected(Connection& conn, const QueryLabel& item) {
  StatusOr<LabelTarget> target = LoadQueryTarget(conn, item.query_id);
  return target.ok() ? target->session_id : "";
}
std::string SessionOfRejected(Connection&, const InlineLabel& item) { return item.session_id; }
std::string SessionOfRejected(Connection&, const InlineLabelView& item) { return item.session_id; }
std::string SessionOfRejected(Connection& conn, const LabelSubmission& item) {
  return std::visit([&](const auto& target) { return SessionOfRejected(conn, target); }, item);
}

// One item in its own savepoint, so a rejected item leaves none of its rows behind.
template <typename Item>
StatusOr<LabelOutcome> IngestInSavepoint(Connection& conn, const Item& item,
                                         const StorageLimits& limits, int64_t now_ms) {
  internal::Savepoint savepoint(conn);
  AR3L_RETURN_IF_ERROR(savepoint.Begin());
  StatusOr<LabelOutcome> outcome = IngestItem(conn, item, limits, now_ms);
  if (!outcome.ok()) {
    if (!IsItemProblem(outcome.status())) return outcome.status();
    LabelOutcome rejected = Outcome(LabelOutcome::Kind::kRejected, 0, outcome.status().message());
    rejected.session_id = SessionOfRejected(conn, item);
    return rejected;
  }
  AR3L_RETURN_IF_ERROR(savepoint.Release());
  return outcome;
}

// The whole batch in one transaction: one commit (one fsync) however many labels.
template <typename Item>
StatusOr<std::vector<LabelOutcome>> IngestBatch(internal::SharedConnection& shared,
                                                const Item* items, size_t count, int64_t now_ms) {
  std::vector<LabelOutcome> outcomes;
  if (count == 0) return outcomes;
  outcomes.reserve(count);
  internal::LockedConnection conn = shared.Lock();
  internal::Transaction transaction(*conn);
  AR3L_RETURN_IF_ERROR(transaction.Begin());
  for (size_t i = 0; i < count; ++i) {
    AR3L_ASSIGN_OR_RETURN(LabelOutcome outcome,
                          IngestInSavepoint(*conn, items[i], shared.options().limits, now_ms));
    outcomes.push_back(std::move(outcome));
  }
  AR3L_RETURN_IF_ERROR(transaction.Commit());
  return outcomes;
}

template <typename Item>
StatusOr<LabelOutcome> IngestSingle(internal::SharedConnection& shared, const Item& item,
                                    int64_t now_ms) {
  AR3L_ASSIGN_OR_RETURN(std::vector<LabelOutcome> outcomes, IngestBatch(shared, &item, 1, now_ms));
  return std::move(outcomes.front());
}

StatusOr<LabelledPair> ReadLabelledPair(const Statement& stmt) {
  constexpr int kFirstFrameColumn = internal::kLabelColumnCount;
  constexpr int kSecondFrameColumn = kFirstFrameColumn + internal::kFrameColumnCount;
  LabelledPair pair;
  pair.label = internal::ReadLabelColumns(stmt, 0);
  AR3L_ASSIGN_OR_RETURN(pair.first, internal::ReadFrameColumns(stmt, kFirstFrameColumn));
  AR3L_ASSIGN_OR_RETURN(pair.second, internal::ReadFrameColumns(stmt, kSecondFrameColumn));
  return pair;
}

}  // namespace

StatusOr<LabelOutcome> LabelRepository::InsertForQuery(int64_t query_id, const LabelRecord& record,
                                                       int64_t now_ms) {
  return IngestSingle(shared_, QueryLabel{query_id, record}, now_ms);
}

StatusOr<LabelOutcome> LabelRepository::InsertInline(const std::string& session_id,
                                                     const Frame& first, const Frame& second,
                                                     const LabelRecord& record, int64_t now_ms) {
  return IngestSingle(shared_, InlineLabelView{session_id, first, second, record}, now_ms);
}

StatusOr<std::vector<LabelOutcome>> LabelRepository::InsertForQueries(
    const std::vector<QueryLabel>& labels, int64_t now_ms) {
  return IngestBatch(shared_, labels.data(), labels.size(), now_ms);
}

StatusOr<std::vector<LabelOutcome>> LabelRepository::InsertInlineBatch(
    const std::vector<InlineLabel>& labels, int64_t now_ms) {
  return IngestBatch(shared_, labels.data(), labels.size(), now_ms);
}

StatusOr<std::vector<LabelOutcome>> LabelRepository::Ingest(
    const std::vector<LabelSubmission>& submissions, int64_t now_ms) {
  return IngestBatch(shared_, submissions.data(), submissions.size(), now_ms);
}

StatusOr<StoredLabel> LabelRepository::Get(int64_t label_id) {
  internal::LockedConnection conn = shared_.Lock();
  return internal::LoadLabel(*conn, label_id);
}

StatusOr<std::vector<LabelledPair>> LabelRepository::ListForSession(const std::string& session_id,
                                                                    int64_t after_label_id,
                                                                    int limit) {
  if (limit < 1 || limit > kMaxListLimit) {
    return InvalidArgumentError("limit must be in [1, " + std::to_string(kMaxListLimit) +
                                "], got " + std::to_string(limit));
  }
  internal::LockedConnection conn = shared_.Lock();
  AR3L_RETURN_IF_ERROR(internal::RequireSession(*conn, session_id));
  AR3L_ASSIGN_OR_RETURN(Statement stmt, conn->Prepare(kListLabelledPairs));
  stmt.BindText(1, session_id).BindInt64(2, after_label_id).BindInt64(3, limit);
  std::vector<LabelledPair> pairs;
  while (true) {
    AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
    if (!has_row) return pairs;
    AR3L_ASSIGN_OR_RETURN(LabelledPair pair, ReadLabelledPair(stmt));
    pairs.push_back(std::move(pair));
  }
}

StatusOr<std::vector<TrainingLabelRef>> LabelRepository::ListTrainingRefs(
    const std::string& session_id, int64_t after_label_id, int limit) {
  if (limit < 1 || limit > kMaxListLimit) {
    return InvalidArgumentError("limit must be in [1, " + std::to_string(kMaxListLimit) +
                                "], got " + std::to_string(limit));
  }
  internal::LockedConnection conn = shared_.Lock();
  AR3L_RETURN_IF_ERROR(internal::RequireSession(*conn, session_id));
  AR3L_ASSIGN_OR_RETURN(
      Statement stmt,
      conn->Prepare("SELECT l.id, l.first_frame_id, l.second_frame_id, l.label, "
                    "COALESCE(l.query_id, o.query_id), f1.ground_truth, f2.ground_truth, "
                    "l.overrules_label_id FROM labels l "
                    "JOIN frames f1 ON f1.id = l.first_frame_id "
                    "JOIN frames f2 ON f2.id = l.second_frame_id "
                    "LEFT JOIN labels o ON o.id = l.overrules_label_id "
                    "WHERE l.session_id = ?1 AND l.id > ?2 ORDER BY l.id LIMIT ?3"));
  stmt.BindText(1, session_id).BindInt64(2, after_label_id).BindInt64(3, limit);
  std::vector<TrainingLabelRef> refs;
  while (true) {
    AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
    if (!has_row) return refs;
    TrainingLabelRef ref;
    ref.label_id = stmt.ColumnInt64(0);
    ref.first_frame_id = stmt.ColumnInt64(1);
    ref.second_frame_id = stmt.ColumnInt64(2);
    ref.label = static_cast<int>(stmt.ColumnInt64(3));
    ref.query_id = stmt.ColumnOptionalInt64(4);
    ref.first_ground_truth = stmt.ColumnOptionalDouble(5);
    ref.second_ground_truth = stmt.ColumnOptionalDouble(6);
    ref.overrules_label_id = stmt.ColumnOptionalInt64(7);
    refs.push_back(ref);
  }
}

StatusOr<int64_t> LabelRepository::CountForSession(const std::string& session_id) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_RETURN_IF_ERROR(internal::RequireSession(*conn, session_id));
  AR3L_ASSIGN_OR_RETURN(Statement stmt,
                        conn->Prepare("SELECT count(*) FROM labels WHERE session_id = ?1"));
  stmt.BindText(1, session_id);
  AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
  return has_row ? stmt.ColumnInt64(0) : 0;
}

StatusOr<StoredLabel> LabelRepository::InsertHuman(int64_t query_id, const LabelRecord& record,
                                                   const std::string& holder, int64_t now_ms) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_RETURN_IF_ERROR(internal::ValidateLabelRecord(record, shared_.options().limits));
  internal::Transaction transaction(*conn);
  AR3L_RETURN_IF_ERROR(transaction.Begin());
  AR3L_ASSIGN_OR_RETURN(Query query, internal::LoadQuery(*conn, query_id));
  AR3L_ASSIGN_OR_RETURN(std::optional<int64_t> existing, ExistingLabelId(*conn, query_id));
  if (existing.has_value()) {
    return FailedPreconditionError("query " + std::to_string(query_id) +
                                   " is labelled already (label " + std::to_string(*existing) +
                                   "): overrule it instead");
  }
  if (query.status == QueryStatus::kLeased && query.labeler_id != holder &&
      query.lease_deadline_unix_ms.value_or(0) > now_ms) {
    return FailedPreconditionError(
        "query " + std::to_string(query_id) + " is leased by labeler '" + query.labeler_id +
        "' for another " + std::to_string((*query.lease_deadline_unix_ms - now_ms + 999) / 1000) +
        " s");
  }
  AR3L_ASSIGN_OR_RETURN(LabelTarget target, LoadQueryTarget(*conn, query_id));
  AR3L_ASSIGN_OR_RETURN(int64_t label_id, InsertLabelRow(*conn, target, record, now_ms));
  AR3L_RETURN_IF_ERROR(MarkLabelled(*conn, query_id, now_ms));
  AR3L_ASSIGN_OR_RETURN(StoredLabel stored, internal::LoadLabel(*conn, label_id));
  AR3L_RETURN_IF_ERROR(transaction.Commit());
  return stored;
}

StatusOr<StoredLabel> LabelRepository::InsertOverrule(int64_t query_id, const LabelRecord& record,
                                                      int64_t now_ms) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_RETURN_IF_ERROR(internal::ValidateLabelRecord(record, shared_.options().limits));
  internal::Transaction transaction(*conn);
  AR3L_RETURN_IF_ERROR(transaction.Begin());
  AR3L_ASSIGN_OR_RETURN(LabelTarget target, LoadQueryTarget(*conn, query_id));
  AR3L_ASSIGN_OR_RETURN(std::optional<int64_t> existing, ExistingLabelId(*conn, query_id));
  if (!existing.has_value()) {
    return FailedPreconditionError("query " + std::to_string(query_id) +
                                   " has no label to overrule yet: label it instead");
  }
  target.query_id.reset();  // the query's own label stays its only one
  AR3L_ASSIGN_OR_RETURN(int64_t label_id, InsertLabelRow(*conn, target, record, now_ms, *existing));
  AR3L_ASSIGN_OR_RETURN(StoredLabel stored, internal::LoadLabel(*conn, label_id));
  AR3L_RETURN_IF_ERROR(transaction.Commit());
  return stored;
}

StatusOr<std::vector<StoredLabel>> LabelRepository::ListForQuery(int64_t query_id) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_ASSIGN_OR_RETURN(Statement stmt,
                        conn->Prepare("SELECT " AR3L_STORAGE_LABEL_COLUMNS(
                            "l") " FROM labels l "
                                 "WHERE l.query_id = ?1 OR l.overrules_label_id = "
                                 "(SELECT id FROM labels WHERE query_id = ?1) ORDER BY l.id"));
  stmt.BindInt64(1, query_id);
  std::vector<StoredLabel> labels;
  while (true) {
    AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
    if (!has_row) return labels;
    labels.push_back(internal::ReadLabelColumns(stmt, 0));
  }
}

}  // namespace ar3l::storage

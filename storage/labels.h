#pragma once

#include <cstdint>
#include <string>
#include <variant>
#include <vector>

#include "common/status.h"
#include "storage/types.h"

namespace ar3l::storage {
namespace internal {
class SharedConnection;
}

// One item of a mixed ingestion batch (IngestLabels carries both kinds).
using LabelSubmission = std::variant<QueryLabel, InlineLabel>;

// VLM preference labels. Ingestion is idempotent by query id and commits before it returns,
// so an outcome of kAccepted or kDuplicate means the label is durable. Per-item problems
// (unknown query, label outside {-1, 0, 1}, malformed frame) are kRejected outcomes and do
// not affect the other items; a storage failure fails the whole call and keeps nothing.
// Every method is safe to call from several threads.
class LabelRepository {
 public:
  static constexpr int kMaxListLimit = 10000;

  explicit LabelRepository(internal::SharedConnection& shared) : shared_(shared) {}

  // Labels a query and marks it labelled. kDuplicate (nothing changes) when the query already
  // has a label; kRejected for an unknown query id or a bad record. A pending, leased or
  // failed query accepts the label.
  StatusOr<LabelOutcome> InsertForQuery(int64_t query_id, const LabelRecord& record,
                                        int64_t now_ms);
  // Stores both frames and the label (no query). kRejected for an unknown session, a bad
  // frame or a bad record.
  StatusOr<LabelOutcome> InsertInline(const std::string& session_id, const Frame& first,
                                      const Frame& second, const LabelRecord& record,
                                      int64_t now_ms);

  // Batch variants: the whole batch is one transaction; outcomes in input order.
  StatusOr<std::vector<LabelOutcome>> InsertForQueries(const std::vector<QueryLabel>& labels,
                                                       int64_t now_ms);
  StatusOr<std::vector<LabelOutcome>> InsertInlineBatch(const std::vector<InlineLabel>& labels,
                                                        int64_t now_ms);
  StatusOr<std::vector<LabelOutcome>> Ingest(const std::vector<LabelSubmission>& submissions,
                                             int64_t now_ms);

  // A person's label (record.source_backend kHumanSource) of a query that has none yet, in
  // one transaction with its checks: FAILED_PRECONDITION when the query is labelled already
  // (overrule it instead) or while another labeler's lease on it runs (`holder` is the
  // person's labeler id: their own lease does not count); NOT_FOUND for an unknown query;
  // INVALID_ARGUMENT for a bad record. Returns the stored label.
  StatusOr<StoredLabel> InsertHuman(int64_t query_id, const LabelRecord& record,
                                    const std::string& holder, int64_t now_ms);
  // A person's label that overrules the query's own label: a new row with the same frames,
  // no query id and overrules_label_id = the query's label, which stays stored unchanged. In
  // training the newest overrule of a pair replaces its label (see ListTrainingRefs).
  // FAILED_PRECONDITION when the query has no label yet; NOT_FOUND; INVALID_ARGUMENT.
  StatusOr<StoredLabel> InsertOverrule(int64_t query_id, const LabelRecord& record, int64_t now_ms);

  // NOT_FOUND for an unknown id.
  StatusOr<StoredLabel> Get(int64_t label_id);
  // A query's label and the overrules of it, oldest first; empty when it has none.
  StatusOr<std::vector<StoredLabel>> ListForQuery(int64_t query_id);

  // The session's labels with id > after_label_id, in id order, at most `limit` (1 ..
  // kMaxListLimit), each with both frames. Pass the last id seen to continue.
  // NOT_FOUND when the session does not exist.
  StatusOr<std::vector<LabelledPair>> ListForSession(const std::string& session_id,
                                                     int64_t after_label_id, int limit);
  // The same labels without their frames (ids and label only): 20k of them read in
  // milliseconds, where ListForSession reads every frame's bytes. NOT_FOUND as above.
  // An overrule comes after the label it overrules (ids grow), with overrules_label_id set
  // and the pair's query id: the reader replaces that label's value with the overrule's.
  StatusOr<std::vector<TrainingLabelRef>> ListTrainingRefs(const std::string& session_id,
                                                           int64_t after_label_id, int limit);
  // NOT_FOUND when the session does not exist.
  StatusOr<int64_t> CountForSession(const std::string& session_id);

 private:
  internal::SharedConnection& shared_;
};

}  // namespace ar3l::storage

#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "common/status.h"
#include "storage/types.h"

namespace ar3l::storage {
namespace internal {
class SharedConnection;
}

// Preference queries waiting for, or holding, a VLM label. A query moves
//   pending --Lease--> leased --label--> labelled
//   leased --Fail or lease expiry--> pending (attempts + 1), or failed at the attempt cap
// (DatabaseOptions::max_query_attempts). A failed query still accepts a late label.
// Every method is safe to call from several threads (and from several processes).
class QueryRepository {
 public:
  static constexpr int kMaxLeaseBatch = 1000;
  static constexpr int64_t kMaxLeaseMs = int64_t{7} * 24 * 3600 * 1000;

  explicit QueryRepository(internal::SharedConnection& shared) : shared_(shared) {}

  // Inserts both frames and a pending query over them in one transaction; returns the query
  // id. INVALID_ARGUMENT for a malformed frame or selection (an unknown strategy, a score that
  // is not finite), NOT_FOUND when the session does not exist.
  StatusOr<int64_t> CreateWithFrames(const std::string& session_id, const Frame& first,
                                     const Frame& second, int64_t now_ms,
                                     const QuerySelection& selection = {});

  // In one transaction: returns expired leases (of every session) to pending (attempts + 1)
  // or marks them failed at the attempt cap, then leases up to max_queries of the oldest pending
  // queries until now_ms + lease_ms. Returns them with their goal and both frames; empty when none
  // is pending. INVALID_ARGUMENT for max_queries, lease_ms or now_ms out of range, NOT_FOUND when
  // the requested session does not exist.
  StatusOr<std::vector<LeasedQuery>> Lease(const LeaseRequest& request, int64_t now_ms);

  // Only the expiry half of Lease, for a periodic sweeper; returns how many leases expired.
  StatusOr<int64_t> ReclaimExpiredLeases(int64_t now_ms);

  // A labeler gave up on a query: attempts + 1, back to pending, or failed at the cap.
  // Returns the query as updated. NOT_FOUND for an unknown id, FAILED_PRECONDITION when the
  // query is already labelled or failed.
  // `count_attempt` false: back to pending as if never leased (a labeler that did not try it).
  StatusOr<Query> Fail(int64_t query_id, const std::string& reason, int64_t now_ms,
                       bool count_attempt = true);

  // NOT_FOUND for an unknown id.
  StatusOr<Query> Get(int64_t query_id);

  // A page of a session's queries, newest first (id < filter.before_id when set), at most
  // filter.limit (1..kMaxListLimit). filter.label / filter.source keep the queries with a
  // label (their own or an overrule) of that value / source_backend. NOT_FOUND when the
  // session does not exist, INVALID_ARGUMENT for a limit out of range.
  static constexpr int kMaxListLimit = 1000;
  StatusOr<std::vector<Query>> ListForSession(const std::string& session_id,
                                              const QueryListFilter& filter);

  // NOT_FOUND when the session does not exist.
  StatusOr<QueryStatusCounts> CountByStatus(const std::string& session_id);
  // Over all sessions (e.g. to scale labelers on the pending count).
  StatusOr<QueryStatusCounts> CountAllByStatus();

 private:
  internal::SharedConnection& shared_;
};

}  // namespace ar3l::storage

// All sessions of one reward server over one database: create, find, list, delete, restore
// on start; label ingestion, query leasing and failing across sessions, and what storage
// holds about them (counts, creation times, checkpoints). Knows nothing of gRPC; the
// database is reached through it only.
#pragma once

#include <map>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "common/mutex.h"
#include "services/reward/engine/session.h"
#include "storage/database.h"

namespace ar3l::reward {

class SessionManager {
 public:
  // Opens every session stored in `db` (newest checkpoint, labels, pending queries). A session
  // whose stored config or newest checkpoint cannot be read (DATA_LOSS) stays stored but
  // unavailable (see Unavailable) rather than keeping the others from being served.
  static StatusOr<std::unique_ptr<SessionManager>> Open(storage::Database* db, EngineLimits limits,
                                                        UnixMsClock clock);
  ~SessionManager();

  // Whether `id` has the form of a session id: [A-Za-z0-9._-]{1,128}.
  static bool ValidId(const std::string& id);

  // `id` empty: one is generated. ALREADY_EXISTS for a taken id, INVALID_ARGUMENT for bad
  // settings or an id outside [A-Za-z0-9._-]{1,128}.
  StatusOr<std::shared_ptr<Session>> Create(const std::string& id, const SessionSettings& settings);
  // NOT_FOUND; for an unavailable session, the DATA_LOSS that keeps it from being opened.
  StatusOr<std::shared_ptr<Session>> Get(const std::string& id) const;
  std::vector<std::shared_ptr<Session>> List() const;  // the sessions being served
  // Stored sessions that Open could not open, by id, with the reason.
  std::map<std::string, Status> Unavailable() const;
  // Stops the session and removes it with everything it owns from the database (an
  // unavailable one too: that is how an operator gives it up).
  Status Delete(const std::string& id);

  // Leases up to `max_queries` pending queries (of one session, or any) for `lease_ms`.
  StatusOr<std::vector<storage::LeasedQuery>> Lease(const std::optional<std::string>& session_id,
                                                    int max_queries, int64_t lease_ms,
                                                    const std::string& labeler_id);
  // Stores labels (one transaction, per-item outcomes in order) and wakes the trainers.
  // Inline pairs are checked first: their session must exist and both frames must decode.
  // A rejection's reason is about the item itself ("inline_pair.second: ...", "unknown query
  // id 7"): the caller knows where the item was in its request and names it.
  StatusOr<std::vector<storage::LabelOutcome>> Ingest(
      const std::vector<storage::LabelSubmission>& submissions);
  // A labeler gives a leased query back: one failed attempt (PENDING again, or FAILED at the
  // cap), or with `count_attempt` false a release that costs no attempt. At the manager's
  // clock; the query as it is now.
  StatusOr<storage::Query> FailQuery(int64_t query_id, const std::string& reason,
                                     bool count_attempt);

  // A person's label of one of `session_id`'s queries (the inspector): a new label of a query
  // that has none (`overrule` false; refused while another labeler holds it), or an overrule
  // of its label. Stored with source "human", counted, and the trainer woken. NOT_FOUND for
  // an unknown session or query, or a query of another session; FAILED_PRECONDITION as in
  // LabelRepository::InsertHuman / InsertOverrule.
  StatusOr<storage::StoredLabel> LabelByPerson(const std::string& session_id, int64_t query_id,
                                               int label, bool overrule,
                                               const std::string& person_labeler_id);

  // Read-only views of what storage holds, for the inspector.
  StatusOr<std::vector<storage::Query>> ListQueries(const std::string& session_id,
                                                    const storage::QueryListFilter& filter) const;
  StatusOr<std::vector<storage::StoredLabel>> ListLabelsOfQuery(int64_t query_id) const;
  // NOT_FOUND unless the frame exists and belongs to `session_id`.
  StatusOr<storage::StoredFrame> GetFrame(const std::string& session_id, int64_t frame_id) const;

  // What storage holds about sessions. Queries by status: of one session, or (nullopt) of all.
  StatusOr<storage::QueryStatusCounts> CountQueries(
      const std::optional<std::string>& session_id) const;
  StatusOr<int64_t> CountLabels(const std::string& session_id) const;
  StatusOr<int64_t> CreatedUnixMs(const std::string& session_id) const;
  // The newest stored checkpoint's version; nullopt when there is none.
  StatusOr<std::optional<int64_t>> LatestCheckpointVersion(const std::string& session_id) const;
  StatusOr<storage::Checkpoint> LoadCheckpoint(const std::string& session_id,
                                               int64_t version) const;

  const EngineLimits& limits() const { return limits_; }
  // Stops every session (final checkpoints). Idempotent.
  Status Shutdown();

 private:
  SessionManager(storage::Database* db, EngineLimits limits, UnixMsClock clock);
  std::string NewId() AR3L_REQUIRES(mutex_);
  // Returns expired leases to pending about once a second, so counts and metrics are
  // current even when no labeler calls Lease (which reclaims too).
  void SweepLeases();

  storage::Database* const db_;
  const EngineLimits limits_;
  const UnixMsClock clock_;
  mutable Mutex mutex_;
  std::map<std::string, std::shared_ptr<Session>> sessions_ AR3L_GUARDED_BY(mutex_);
  // Stored but not opened, and why.
  std::map<std::string, Status> unavailable_ AR3L_GUARDED_BY(mutex_);
  uint64_t id_counter_ AR3L_GUARDED_BY(mutex_) = 0;

  Mutex sweeper_mutex_;
  CondVar sweeper_wake_;
  bool stopping_ AR3L_GUARDED_BY(sweeper_mutex_) = false;
  std::thread sweeper_;
};

}  // namespace ar3l::reward

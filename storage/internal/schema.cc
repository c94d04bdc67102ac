#include "storage/internal/schema.h"

#include <string>

namespace ar3l::storage::internal {
namespace {

// Version 1: the whole initial schema. Tables are STRICT (types enforced, SQLite >= 3.37).
// Every foreign key's child column is indexed, otherwise deleting a session would scan the
// child tables once per deleted parent row.
constexpr char kInitialSchema[] = R"sql(
CREATE TABLE sessions (
  id TEXT PRIMARY KEY NOT NULL CHECK (length(id) > 0),
  goal TEXT NOT NULL,
  config TEXT NOT NULL,
  model_version INTEGER NOT NULL DEFAULT 0 CHECK (model_version >= 0),
  created_unix_ms INTEGER NOT NULL
) STRICT;

CREATE TABLE frames (
  id INTEGER PRIMARY KEY,
  session_id TEXT NOT NULL REFERENCES sessions (id),
  env_id TEXT NOT NULL,
  episode_id TEXT NOT NULL,
  step INTEGER NOT NULL CHECK (step >= 0),
  encoding TEXT NOT NULL CHECK (encoding IN ('png', 'jpeg', 'raw')),
  width INTEGER NOT NULL CHECK (width >= 0),
  height INTEGER NOT NULL CHECK (height >= 0),
  data BLOB NOT NULL CHECK (length(data) > 0),
  size_bytes INTEGER NOT NULL CHECK (size_bytes = length(data)),
  ground_truth REAL,
  created_unix_ms INTEGER NOT NULL,
  CHECK (encoding != 'raw' OR size_bytes = width * height * 3)
) STRICT;
CREATE INDEX frames_by_session ON frames (session_id);

CREATE TABLE queries (
  id INTEGER PRIMARY KEY,
  session_id TEXT NOT NULL REFERENCES sessions (id),
  first_frame_id INTEGER NOT NULL REFERENCES frames (id),
  second_frame_id INTEGER NOT NULL REFERENCES frames (id),
  status TEXT NOT NULL DEFAULT 'pending'
      CHECK (status IN ('pending', 'leased', 'labelled', 'failed')),
  lease_deadline_unix_ms INTEGER,
  labeler_id TEXT NOT NULL DEFAULT '',
  attempts INTEGER NOT NULL DEFAULT 0 CHECK (attempts >= 0),
  last_error TEXT NOT NULL DEFAULT '',
  created_unix_ms INTEGER NOT NULL,
  updated_unix_ms INTEGER NOT NULL,
  CHECK ((status = 'leased') = (lease_deadline_unix_ms IS NOT NULL)),
  CHECK (first_frame_id != second_frame_id)
) STRICT;
-- Lease takes the oldest pending queries of any session (this index) or of one session
-- (queries_by_session_status, whose entries are in id order within a status).
CREATE INDEX queries_pending ON queries (id) WHERE status = 'pending';
-- Lease first returns expired leases to pending.
CREATE INDEX queries_leased_by_deadline ON queries (lease_deadline_unix_ms)
    WHERE status = 'leased';
-- CountByStatus, per-session Lease, and the session_id foreign key.
CREATE INDEX queries_by_session_status ON queries (session_id, status);
CREATE INDEX queries_by_first_frame ON queries (first_frame_id);
CREATE INDEX queries_by_second_frame ON queries (second_frame_id);

CREATE TABLE labels (
  id INTEGER PRIMARY KEY,
  query_id INTEGER UNIQUE REFERENCES queries (id),  -- NULL for inline pairs
  session_id TEXT NOT NULL REFERENCES sessions (id),
  first_frame_id INTEGER NOT NULL REFERENCES frames (id),
  second_frame_id INTEGER NOT NULL REFERENCES frames (id),
  label INTEGER NOT NULL CHECK (label IN (-1, 0, 1)),
  source_backend TEXT NOT NULL,
  model TEXT NOT NULL,
  prompt_style TEXT NOT NULL,
  raw_answer TEXT NOT NULL,
  latency_ms INTEGER NOT NULL CHECK (latency_ms >= 0),
  input_tokens INTEGER NOT NULL CHECK (input_tokens >= 0),
  output_tokens INTEGER NOT NULL CHECK (output_tokens >= 0),
  created_unix_ms INTEGER NOT NULL
) STRICT;
-- A trainer reads a session's labels incrementally by id.
CREATE INDEX labels_by_session ON labels (session_id, id);
CREATE INDEX labels_by_first_frame ON labels (first_frame_id);
CREATE INDEX labels_by_second_frame ON labels (second_frame_id);

CREATE TABLE checkpoints (
  id INTEGER PRIMARY KEY,
  session_id TEXT NOT NULL REFERENCES sessions (id),
  version INTEGER NOT NULL CHECK (version >= 0),
  blob BLOB NOT NULL,
  size_bytes INTEGER NOT NULL CHECK (size_bytes = length(blob)),
  metrics TEXT NOT NULL,
  created_unix_ms INTEGER NOT NULL,
  UNIQUE (session_id, version)
) STRICT;

CREATE TABLE vlm_cache (
  key TEXT PRIMARY KEY NOT NULL CHECK (length(key) > 0),
  answer TEXT NOT NULL,
  backend TEXT NOT NULL,
  model TEXT NOT NULL,
  input_tokens INTEGER NOT NULL CHECK (input_tokens >= 0),
  output_tokens INTEGER NOT NULL CHECK (output_tokens >= 0),
  created_unix_ms INTEGER NOT NULL,
  hits INTEGER NOT NULL DEFAULT 0 CHECK (hits >= 0)
) STRICT, WITHOUT ROWID;
)sql";

// Version 2: results of offline labelling jobs (`ar3l-labeler batch` / `eval`), one row per
// (job, item), and which labelled items went to which reward session. A labeler database has
// these tables; a reward-server database simply leaves them empty.
constexpr char kBatchLabels[] = R"sql(
CREATE TABLE batch_labels (
  job TEXT NOT NULL CHECK (length(job) > 0),
  item_key TEXT NOT NULL CHECK (length(item_key) > 0),
  ordinal INTEGER NOT NULL,
  task TEXT NOT NULL,
  first_ref TEXT NOT NULL,
  second_ref TEXT NOT NULL,
  truth INTEGER CHECK (truth IN (-1, 0, 1)),
  status TEXT NOT NULL CHECK (status IN ('labelled', 'invalid', 'failed')),
  label INTEGER CHECK (label IN (-1, 0, 1)),
  error TEXT NOT NULL,
  raw_answers TEXT NOT NULL,
  backend TEXT NOT NULL,
  model TEXT NOT NULL,
  prompt_style TEXT NOT NULL,
  settings TEXT NOT NULL,
  latency_ms INTEGER NOT NULL CHECK (latency_ms >= 0),
  input_tokens INTEGER NOT NULL CHECK (input_tokens >= 0),
  output_tokens INTEGER NOT NULL CHECK (output_tokens >= 0),
  attempts INTEGER NOT NULL CHECK (attempts >= 0),
  cached INTEGER NOT NULL CHECK (cached IN (0, 1)),
  created_unix_ms INTEGER NOT NULL,
  CHECK ((status = 'labelled') = (label IS NOT NULL)),
  PRIMARY KEY (job, item_key)
) STRICT, WITHOUT ROWID;

-- The foreign key's child columns are the primary key's prefix, so they are indexed.
CREATE TABLE batch_pushes (
  job TEXT NOT NULL,
  item_key TEXT NOT NULL,
  destination TEXT NOT NULL CHECK (length(destination) > 0),
  label_id INTEGER NOT NULL,
  pushed_unix_ms INTEGER NOT NULL,
  PRIMARY KEY (job, item_key, destination),
  FOREIGN KEY (job, item_key) REFERENCES batch_labels (job, item_key) ON DELETE CASCADE
) STRICT, WITHOUT ROWID;
)sql";

// Version 3: how the sampler chose each query (issue 16's active query selection). Rows from
// before keep '' and no score.
constexpr char kQuerySelection[] = R"sql(
ALTER TABLE queries ADD COLUMN selected_by TEXT NOT NULL DEFAULT ''
    CHECK (selected_by IN ('', 'uniform', 'disagreement', 'entropy'));
ALTER TABLE queries ADD COLUMN selection_score REAL;
)sql";

// Version 4: human labels that overrule a stored label (issue 17's inspector). An overrule is
// a label row of its own, with no query id (a query keeps exactly one label of its own) and the
// id of the label it overrules; the overruled label stays as it was, for the audit trail.
constexpr char kLabelOverrules[] = R"sql(
ALTER TABLE labels ADD COLUMN overrules_label_id INTEGER REFERENCES labels (id);
CREATE INDEX labels_by_overruled ON labels (overrules_label_id)
    WHERE overrules_label_id IS NOT NULL;
)sql";

StatusOr<int64_t> ReadUserVersion(Connection& conn) {
  return conn.QueryInt64("PRAGMA user_version");
}

// A file that already holds another application's tables must not get ours mixed in.
Status CheckOwnership(Connection& conn, int64_t user_version) {
  AR3L_ASSIGN_OR_RETURN(int64_t application_id, conn.QueryInt64("PRAGMA application_id"));
  if (application_id == kApplicationId) return Status::Ok();
  if (application_id != 0) {
    return FailedPreconditionError("not an AR3L database (application_id " +
                                   std::to_string(application_id) + ")");
  }
  AR3L_ASSIGN_OR_RETURN(int64_t object_count,
                        conn.QueryInt64("SELECT count(*) FROM sqlite_schema"));
  // Ours before migration 1 ran: a new file (or one left empty by a failed first open).
  if (user_version != 0 || object_count != 0) {
    return FailedPreconditionError(
        "not an AR3L database (it has tables or a user_version but no AR3L application_id)");
  }
  return Status::Ok();
}

Status ApplyMigration(Connection& conn, const Migration& migration) {
  Transaction transaction(conn);
  AR3L_RETURN_IF_ERROR(transaction.Begin());
  // Re-read under the write lock: another process may have migrated in the meantime.
  AR3L_ASSIGN_OR_RETURN(int64_t version, ReadUserVersion(conn));
  if (version >= migration.version) return Status::Ok();
  if (version != migration.version - 1) {
    return InternalError("schema migration " + std::to_string(migration.version) +
                         " found user_version " + std::to_string(version));
  }
  Status applied = conn.ExecuteScript(migration.sql);
  if (!applied.ok()) {
    return Status(applied.code(), "schema migration " + std::to_string(migration.version) + " (" +
                                      migration.description + "): " + applied.message());
  }
  // PRAGMA takes no parameters; the values are constants from this file, not input.
  AR3L_RETURN_IF_ERROR(
      conn.ExecuteScript("PRAGMA application_id = " + std::to_string(kApplicationId)));
  AR3L_RETURN_IF_ERROR(
      conn.ExecuteScript("PRAGMA user_version = " + std::to_string(migration.version)));
  return transaction.Commit();
}

}  // namespace

std::vector<Migration> Migrations() {
  return {
      {1, "initial schema", kInitialSchema},
      {2, "batch labelling results", kBatchLabels},
      {3, "query selection", kQuerySelection},
      {4, "label overrules", kLabelOverrules},
  };
}

int LatestSchemaVersion() { return Migrations().back().version; }

Status Migrate(Connection& conn, const std::vector<Migration>& migrations) {
  AR3L_ASSIGN_OR_RETURN(int64_t version, ReadUserVersion(conn));
  const int latest = migrations.empty() ? 0 : migrations.back().version;
  AR3L_RETURN_IF_ERROR(CheckOwnership(conn, version));
  if (version > latest) {
    return FailedPreconditionError("database schema version " + std::to_string(version) +
                                   " is newer than this build supports (" + std::to_string(latest) +
                                   "); upgrade AR3L or open a backup made by this version");
  }
  for (const Migration& migration : migrations) {
    if (migration.version <= version) continue;
    AR3L_RETURN_IF_ERROR(ApplyMigration(conn, migration));
  }
  return Status::Ok();
}

}  // namespace ar3l::storage::internal

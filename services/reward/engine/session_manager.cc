#include "services/reward/engine/session_manager.h"

#include <random>

#include "common/thread_name.h"
#include "services/reward/engine/stored_frames.h"

namespace ar3l::reward {
namespace {

// The rejection's reason is what counts (LabelOutcome keeps the message only).
Status CheckInlineFrame(const storage::Frame& frame, const DecodeLimits& limits) {
  return DecodeRgb(ViewOf(frame), limits).status();
}

}  // namespace

bool SessionManager::ValidId(const std::string& id) {
  if (id.empty() || id.size() > 128) return false;
  for (char c : id) {
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '.' && c != '_' && c != '-')
      return false;
  }
  return true;
}

SessionManager::SessionManager(storage::Database* db, EngineLimits limits, UnixMsClock clock)
    : db_(db), limits_(limits), clock_(clock ? std::move(clock) : UnixMsClock(SystemNowMs)) {}

SessionManager::~SessionManager() { (void)Shutdown(); }

StatusOr<std::unique_ptr<SessionManager>> SessionManager::Open(storage::Database* db,
                                                               EngineLimits limits,
                                                               UnixMsClock clock) {
  std::unique_ptr<SessionManager> manager(new SessionManager(db, limits, std::move(clock)));
  auto stored = db->sessions().List();
  if (!stored.ok()) return stored.status();
  // A session that cannot be read is set aside, not fatal: one bad row must not keep every
  // other session of the database from being served. It stays stored, untouched.
  std::map<std::string, std::shared_ptr<Session>> sessions;
  std::map<std::string, Status> unavailable;
  for (const storage::Session& row : *stored) {
    auto settings = SessionSettings::FromText(row.config);
    if (!settings.ok()) {
      unavailable.emplace(
          row.id, DataLossError("session " + row.id +
                                ": stored config unreadable: " + settings.status().message()));
      continue;
    }
    auto session = Session::Open(row.id, *settings, db, limits, manager->clock_);
    if (!session.ok()) {
      // DATA_LOSS is this session's own data (its newest checkpoint); anything else, e.g.
      // the database failing, would fail the others too.
      if (session.status().code() != StatusCode::kDataLoss) return session.status();
      const std::string message = session.status().message();
      const std::string named = "session " + row.id + ": ";
      unavailable.emplace(row.id,
                          DataLossError(message.rfind(named, 0) == 0 ? message : named + message));
      continue;
    }
    sessions.emplace(row.id, std::move(*session));
  }
  {
    MutexLock lock(&manager->mutex_);
    manager->sessions_ = std::move(sessions);
    manager->unavailable_ = std::move(unavailable);
  }
  manager->sweeper_ = std::thread([m = manager.get()] { m->SweepLeases(); });
  NameThread(manager->sweeper_, "ar3l-leases");
  return manager;
}

std::string SessionManager::NewId() {
  static constexpr char kHex[] = "0123456789abcdef";
  std::random_device device;
  std::mt19937_64 rng((uint64_t(device()) << 32) ^ device() ^ uint64_t(clock_()) ^ ++id_counter_);
  std::string id = "s-";
  for (int i = 0; i < 16; ++i) id += kHex[rng() % 16];
  return id;
}

StatusOr<std::shared_ptr<Session>> SessionManager::Create(const std::string& requested_id,
                                                          const SessionSettings& settings) {
  AR3L_RETURN_IF_ERROR(settings.Validate());
  // What is stored must read back as it is, or the session is lost on the next restart.
  const std::string config = settings.ToText();
  auto reread = SessionSettings::FromText(config);
  if (!reread.ok()) {
    return InternalError("config: the stored text would not read back: " +
                         reread.status().message());
  }
  if (reread->ToText() != config) {
    return InternalError("config: the stored text would read back as a different config");
  }
  MutexLock lock(&mutex_);
  const std::string id = requested_id.empty() ? NewId() : requested_id;
  if (!ValidId(id)) {
    return InvalidArgumentError("session_id '" + id + "': use 1-128 of [A-Za-z0-9._-]");
  }
  if (sessions_.count(id)) return AlreadyExistsError("session " + id + " already exists");
  if (auto it = unavailable_.find(id); it != unavailable_.end()) {
    return AlreadyExistsError("session " + id + " already exists, unavailable (" +
                              it->second.message() + "); delete it first");
  }
  storage::Session row;
  row.id = id;
  row.goal = settings.goal;
  row.config = config;
  auto created = db_->sessions().Create(row, clock_());
  if (!created.ok()) return created.status();
  auto session = Session::Open(id, settings, db_, limits_, clock_);
  if (!session.ok()) {
    (void)db_->sessions().Delete(id);  // keep the database and the map in step
    return session.status();
  }
  std::shared_ptr<Session> shared = std::move(*session);
  sessions_.emplace(id, shared);
  return shared;
}

StatusOr<std::shared_ptr<Session>> SessionManager::Get(const std::string& id) const {
  MutexLock lock(&mutex_);
  auto it = sessions_.find(id);
  if (it != sessions_.end()) return it->second;
  auto unavailable = unavailable_.find(id);
  if (unavailable != unavailable_.end()) return unavailable->second;
  return NotFoundError("session '" + id + "' not found");
}

std::vector<std::shared_ptr<Session>> SessionManager::List() const {
  MutexLock lock(&mutex_);
  std::vector<std::shared_ptr<Session>> out;
  for (const auto& [id, session] : sessions_) out.push_back(session);
  return out;
}

std::map<std::string, Status> SessionManager::Unavailable() const {
  MutexLock lock(&mutex_);
  return unavailable_;
}

Status SessionManager::Delete(const std::string& id) {
  std::shared_ptr<Session> session;
  {
    MutexLock lock(&mutex_);
    auto it = sessions_.find(id);
    if (it != sessions_.end()) {
      session = std::move(it->second);
      sessions_.erase(it);
    } else if (unavailable_.erase(id) == 0) {
      return NotFoundError("session '" + id + "' not found");
    }
  }
  if (session) (void)session->Shutdown();  // in-flight calls keep their reference until done
  return db_->sessions().Delete(id);
}

StatusOr<std::vector<storage::LeasedQuery>> SessionManager::Lease(
    const std::optional<std::string>& session_id, int max_queries, int64_t lease_ms,
    const std::string& labeler_id) {
  if (session_id) {
    auto session = Get(*session_id);
    if (!session.ok()) return session.status();
  }
  storage::LeaseRequest request;
  request.session_id = session_id;
  request.max_queries = max_queries;
  request.lease_ms = lease_ms;
  request.labeler_id = labeler_id;
  return db_->queries().Lease(request, clock_());
}

StatusOr<std::vector<storage::LabelOutcome>> SessionManager::Ingest(
    const std::vector<storage::LabelSubmission>& submissions) {
  // Inline pairs that cannot be stored are rejected here, the rest go in one transaction.
  std::vector<std::optional<storage::LabelOutcome>> early(submissions.size());
  std::vector<storage::LabelSubmission> passed;
  std::vector<size_t> passed_index;
  for (size_t i = 0; i < submissions.size(); ++i) {
    if (const auto* pair = std::get_if<storage::InlineLabel>(&submissions[i])) {
      Status status = Get(pair->session_id).status().WithPrefix("inline_pair.session_id");
      const bool unknown_session = !status.ok();
      if (status.ok()) {
        status = CheckInlineFrame(pair->first, limits_.decode).WithPrefix("inline_pair.first");
      }
      if (status.ok()) {
        status = CheckInlineFrame(pair->second, limits_.decode).WithPrefix("inline_pair.second");
      }
      if (!status.ok()) {
        early[i] = storage::LabelOutcome{storage::LabelOutcome::Kind::kRejected, 0,
                                         status.message(), unknown_session ? "" : pair->session_id};
        continue;
      }
    }
    passed.push_back(submissions[i]);
    passed_index.push_back(i);
  }
  std::vector<storage::LabelOutcome> stored;
  if (!passed.empty()) {
    auto result = db_->labels().Ingest(passed, clock_());
    if (!result.ok()) return result.status();
    stored = std::move(*result);
  }
  std::vector<storage::LabelOutcome> outcomes(submissions.size());
  for (size_t i = 0; i < submissions.size(); ++i) {
    if (early[i]) outcomes[i] = *early[i];
  }
  bool any_accepted = false;
  for (size_t j = 0; j < stored.size(); ++j) {
    outcomes[passed_index[j]] = stored[j];
    any_accepted |= stored[j].kind == storage::LabelOutcome::Kind::kAccepted;
  }
  for (const storage::LabelOutcome& outcome : outcomes) {
    if (outcome.session_id.empty()) continue;
    auto session = Get(outcome.session_id);
    if (!session.ok()) continue;
    if (outcome.kind == storage::LabelOutcome::Kind::kAccepted) {
      (*session)->CountStoredLabel();  // committed above: stored, as the caller is told
    } else {
      (*session)->CountUnusedLabel(outcome.kind == storage::LabelOutcome::Kind::kDuplicate);
    }
  }
  if (any_accepted) {
    for (const auto& session : List()) session->NotifyLabels();
  }
  return outcomes;
}

StatusOr<storage::StoredLabel> SessionManager::LabelByPerson(const std::string& session_id,
                                                             int64_t query_id, int label,
                                                             bool overrule,
                                                             const std::string& person_labeler_id) {
  AR3L_ASSIGN_OR_RETURN(std::shared_ptr<Session> session, Get(session_id));
  AR3L_ASSIGN_OR_RETURN(const storage::Query query, db_->queries().Get(query_id));
  if (query.session_id != session_id) {
    return NotFoundError("query " + std::to_string(query_id) + " is not one of session " +
                         session_id + "'s");
  }
  storage::LabelRecord record;
  record.label = label;
  record.source_backend = storage::kHumanSource;
  record.model = person_labeler_id;
  record.prompt_style = overrule ? "overrule" : "label";
  const int64_t now = clock_();
  auto stored = overrule ? db_->labels().InsertOverrule(query_id, record, now)
                         : db_->labels().InsertHuman(query_id, record, person_labeler_id, now);
  if (!stored.ok()) return stored.status();
  session->CountStoredLabel();
  session->CountHumanLabel();
  session->NotifyLabels();
  return stored;
}

StatusOr<std::vector<storage::Query>> SessionManager::ListQueries(
    const std::string& session_id, const storage::QueryListFilter& filter) const {
  return db_->queries().ListForSession(session_id, filter);
}

StatusOr<std::vector<storage::StoredLabel>> SessionManager::ListLabelsOfQuery(
    int64_t query_id) const {
  return db_->labels().ListForQuery(query_id);
}

StatusOr<storage::StoredFrame> SessionManager::GetFrame(const std::string& session_id,
                                                        int64_t frame_id) const {
  auto frame = db_->frames().Get(frame_id);
  if (!frame.ok() || frame->session_id != session_id) {
    return NotFoundError("frame " + std::to_string(frame_id) + " is not one of session " +
                         session_id + "'s");
  }
  return frame;
}

StatusOr<storage::Query> SessionManager::FailQuery(int64_t query_id, const std::string& reason,
                                                   bool count_attempt) {
  return db_->queries().Fail(query_id, reason, clock_(), count_attempt);
}

StatusOr<storage::QueryStatusCounts> SessionManager::CountQueries(
    const std::optional<std::string>& session_id) const {
  return session_id ? db_->queries().CountByStatus(*session_id) : db_->queries().CountAllByStatus();
}

StatusOr<int64_t> SessionManager::CountLabels(const std::string& session_id) const {
  return db_->labels().CountForSession(session_id);
}

StatusOr<int64_t> SessionManager::CreatedUnixMs(const std::string& session_id) const {
  AR3L_ASSIGN_OR_RETURN(const storage::Session row, db_->sessions().Get(session_id));
  return row.created_unix_ms;
}

StatusOr<std::optional<int64_t>> SessionManager::LatestCheckpointVersion(
    const std::string& session_id) const {
  AR3L_ASSIGN_OR_RETURN(const auto versions, db_->checkpoints().ListVersions(session_id));
  if (versions.empty()) return std::optional<int64_t>();
  return std::optional<int64_t>(versions.back().version);
}

StatusOr<storage::Checkpoint> SessionManager::LoadCheckpoint(const std::string& session_id,
                                                             int64_t version) const {
  return db_->checkpoints().Load(session_id, version);
}

void SessionManager::SweepLeases() {
  MutexLock lock(&sweeper_mutex_);
  while (!sweeper_wake_.WaitFor(&sweeper_mutex_, std::chrono::seconds(1),
                                [&]() AR3L_REQUIRES(sweeper_mutex_) { return stopping_; })) {
    (void)db_->queries().ReclaimExpiredLeases(clock_());
  }
}

Status SessionManager::Shutdown() {
  {
    MutexLock lock(&sweeper_mutex_);
    stopping_ = true;
    sweeper_wake_.SignalAll();
  }
  if (sweeper_.joinable() && sweeper_.get_id() != std::this_thread::get_id()) sweeper_.join();
  Status first_error;
  const auto sessions = List();
  for (const auto& session : sessions) session->RequestStop();
  for (const auto& session : sessions) {
    Status s = session->Shutdown();
    if (!s.ok() && first_error.ok()) first_error = s;
  }
  return first_error;
}

}  // namespace ar3l::reward

#include "services/reward/server/reward_service.h"

#include <cstring>
#include <exception>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "services/reward/server/convert.h"
#include "services/reward/server/session_to_proto.h"
#include "services/server_support/grpc_support.h"

namespace ar3l::reward::server {
namespace {

using SteadyClock = std::chrono::steady_clock;

const char* CodeName(grpc::StatusCode code) {
  return StatusCodeName(static_cast<StatusCode>(code));
}

// A value read from storage for a report, or unset when it could not be read.
template <typename T>
std::optional<T> IfRead(StatusOr<T> read) {
  return read.ok() ? std::optional<T>(std::move(*read)) : std::nullopt;
}

}  // namespace

RewardServiceImpl::RewardServiceImpl(SessionManager* manager, MetricsRegistry* metrics,
                                     ServiceOptions options)
    : manager_(manager),
      options_(std::move(options)),
      start_unix_ms_(SystemNowMs()),
      metrics_(metrics, manager),
      streams_(manager, &calls_, &metrics_,
               RewardStreams::Limits{options_.max_observations, options_.max_relabel_frames}) {
  InstallRawStreamHandlers();
}

template <typename Body>
grpc::Status RewardServiceImpl::Serve(const char* rpc, grpc::ServerContext* context, Body body,
                                      bool counts_work_per_message) {
  const auto start = SteadyClock::now();
  grpc::Status result;
  result = CheckBearerToken(*context, options_.auth_token);
  CallTracker::CallScope call(&calls_, context, /*stream=*/counts_work_per_message,
                              /*stops_early=*/std::strcmp(rpc, "Train") == 0);
  std::optional<CallTracker::WorkScope> work;
  if (!counts_work_per_message) work.emplace(&calls_);
  if (result.ok() && calls_.draining()) {  // a new call, stream or not
    result = ToGrpcStatus(calls_.Refuse());
  } else if (result.ok()) {
    try {
      result = ToGrpcStatus(body());
    } catch (const std::exception& e) {  // a bug must not take the server down
      result = grpc::Status(grpc::StatusCode::INTERNAL, std::string(rpc) + ": " + e.what());
    }
  }
  if (call.ended()) {
    // EndOpenCalls has answered it already; the handler saw the end of its stream.
    result = grpc::Status(grpc::StatusCode::UNAVAILABLE, kShuttingDown);
  } else if (result.error_code() == grpc::StatusCode::CANCELLED && calls_.draining()) {
    // Work the engine gave up because the server stops: shutdown, not the client's cancel.
    result = grpc::Status(grpc::StatusCode::UNAVAILABLE,
                          std::string(kShuttingDown) + ": " + result.error_message());
  }
  metrics_.CountCall(rpc, CodeName(result.error_code()), start);
  return result;
}

void RewardServiceImpl::FillSession(const Session& session, v1::Session* out) const {
  SessionToProto(session, IfRead(manager_->CreatedUnixMs(session.id())),
                 IfRead(manager_->CountQueries(session.id())), out);
}

void RewardServiceImpl::FillModelInfo(const Session& session, v1::ModelInfo* out) const {
  const std::optional<std::optional<int64_t>> latest =
      IfRead(manager_->LatestCheckpointVersion(session.id()));
  ModelInfoToProto(session, IfRead(manager_->CountLabels(session.id())),
                   latest ? *latest : std::nullopt, out);
}

grpc::Status RewardServiceImpl::CreateSession(grpc::ServerContext* context,
                                              const v1::CreateSessionRequest* request,
                                              v1::Session* response) {
  return Serve("CreateSession", context, [&]() -> Status {
    AR3L_ASSIGN_OR_RETURN(const SessionSettings settings,
                          SettingsFromProto(request->config(), options_.default_precision));
    if (!InferencePrecisionSupported(settings.model.inference_precision)) {
      return FailedPreconditionError(
          std::string("config.inference_precision: ") +
          InferencePrecisionName(settings.model.inference_precision) +
          " is not available on this server's CPU (it needs AVX-512 BF16 and LibTorch with "
          "oneDNN); use fp32");
    }
    AR3L_ASSIGN_OR_RETURN(const auto session, manager_->Create(request->session_id(), settings));
    FillSession(*session, response);
    return Status::Ok();
  });
}

grpc::Status RewardServiceImpl::GetSession(grpc::ServerContext* context,
                                           const v1::GetSessionRequest* request,
                                           v1::Session* response) {
  return Serve("GetSession", context, [&]() -> Status {
    AR3L_RETURN_IF_ERROR(RequireSessionId(request->session_id()));
    AR3L_ASSIGN_OR_RETURN(const auto session, manager_->Get(request->session_id()));
    FillSession(*session, response);
    return Status::Ok();
  });
}

grpc::Status RewardServiceImpl::ListSessions(grpc::ServerContext* context,
                                             const v1::ListSessionsRequest* request,
                                             v1::ListSessionsResponse* response) {
  return Serve("ListSessions", context, [&]() -> Status {
    if (request->page_size() > 1000) return InvalidArgumentError("page_size: at most 1000");
    // Tokens are the last session id of the previous page (that session may be gone since).
    if (!request->page_token().empty() && !SessionManager::ValidId(request->page_token())) {
      return InvalidArgumentError(
          "page_token: not a session id (1-128 of [A-Za-z0-9._-]); pass the previous page's "
          "next_page_token");
    }
    const uint32_t page_size = request->page_size() == 0 ? 100 : request->page_size();
    for (const auto& session : manager_->List()) {  // ordered by id
      if (!request->page_token().empty() && session->id() <= request->page_token()) continue;
      if (static_cast<uint32_t>(response->sessions_size()) == page_size) {
        response->set_next_page_token(response->sessions(response->sessions_size() - 1).id());
        break;
      }
      FillSession(*session, response->add_sessions());
    }
    return Status::Ok();
  });
}

grpc::Status RewardServiceImpl::DeleteSession(grpc::ServerContext* context,
                                              const v1::DeleteSessionRequest* request,
                                              v1::DeleteSessionResponse*) {
  return Serve("DeleteSession", context, [&]() -> Status {
    AR3L_RETURN_IF_ERROR(RequireSessionId(request->session_id()));
    return manager_->Delete(request->session_id());
  });
}

grpc::Status RewardServiceImpl::ComputeRewards(grpc::ServerContext* context,
                                               const v1::ComputeRewardsRequest* request,
                                               v1::ComputeRewardsResponse* response) {
  return Serve("ComputeRewards", context, [&] { return streams_.Compute(*request, response); });
}

grpc::Status RewardServiceImpl::StreamRewardsRaw(grpc::ServerContext* context,
                                                 RawRewardStream* stream) {
  return Serve(
      "StreamRewards", context, [&] { return streams_.AnswerStream(stream); },
      /*counts_work_per_message=*/true);
}

grpc::Status RewardServiceImpl::RelabelRewardsRaw(grpc::ServerContext* context,
                                                  RawRelabelStream* stream) {
  return Serve(
      "RelabelRewards", context, [&] { return streams_.AnswerRelabel(stream); },
      /*counts_work_per_message=*/true);
}

grpc::Status RewardServiceImpl::LeaseQueries(grpc::ServerContext* context,
                                             const v1::LeaseQueriesRequest* request,
                                             v1::LeaseQueriesResponse* response) {
  return Serve("LeaseQueries", context, [&]() -> Status {
    const int max_queries =
        request->max_queries() == 0 ? 1 : static_cast<int>(request->max_queries());
    if (max_queries > 1000) return InvalidArgumentError("max_queries: at most 1000");
    if (request->max_wait_ms() > 30000) return InvalidArgumentError("max_wait_ms: at most 30000");
    AR3L_RETURN_IF_ERROR(CheckLabelerId(request->labeler_id()));
    const int64_t lease_ms = request->lease_ms() == 0 ? 300000 : request->lease_ms();
    std::optional<std::string> session_id;
    if (!request->session_id().empty()) session_id = request->session_id();
    const auto deadline = SteadyClock::now() + std::chrono::milliseconds(request->max_wait_ms());
    for (;;) {
      AR3L_ASSIGN_OR_RETURN(const auto leased, manager_->Lease(session_id, max_queries, lease_ms,
                                                               request->labeler_id()));
      for (const auto& query : leased) QueryToProto(query, response->add_queries());
      if (!leased.empty() || SteadyClock::now() >= deadline || context->IsCancelled() ||
          calls_.draining())
        return Status::Ok();
      std::this_thread::sleep_for(std::chrono::milliseconds(50));  // long-poll
    }
  });
}

grpc::Status RewardServiceImpl::IngestLabels(grpc::ServerContext* context,
                                             const v1::IngestLabelsRequest* request,
                                             v1::IngestLabelsResponse* response) {
  return Serve("IngestLabels", context, [&]() -> Status {
    if (static_cast<uint32_t>(request->labels_size()) > options_.max_labels) {
      return ResourceExhaustedError("labels: " + std::to_string(request->labels_size()) +
                                    " in one call, at most " + std::to_string(options_.max_labels));
    }
    // Conversion and the engine name the problem within the item; its place here names it.
    auto where = [](size_t i) { return "labels[" + std::to_string(i) + "]"; };
    std::vector<storage::LabelSubmission> submissions;
    std::vector<size_t> position;
    for (int i = 0; i < request->labels_size(); ++i) {
      v1::IngestLabelsResponse::Item* item = response->add_items();
      auto submission = SubmissionFromProto(request->labels(i));
      if (!submission.ok()) {
        item->set_outcome(v1::IngestLabelsResponse::Item::REJECTED);
        item->set_reason(ItemReason(where(i), submission.status().message()));
        continue;
      }
      submissions.push_back(std::move(*submission));
      position.push_back(i);
    }
    AR3L_ASSIGN_OR_RETURN(const auto outcomes, manager_->Ingest(submissions));
    for (size_t j = 0; j < outcomes.size(); ++j) {
      const storage::LabelOutcome& outcome = outcomes[j];
      v1::IngestLabelsResponse::Item* item = response->mutable_items(static_cast<int>(position[j]));
      item->set_outcome(OutcomeToProto(outcome.kind));
      if (outcome.kind == storage::LabelOutcome::Kind::kRejected) {
        item->set_reason(ItemReason(where(position[j]), outcome.reason));
      }
      item->set_label_id(outcome.label_id);
    }
    for (const auto& item : response->items()) {
      metrics_.CountLabel(v1::IngestLabelsResponse::Item::Outcome_Name(item.outcome()));
    }
    return Status::Ok();
  });
}

grpc::Status RewardServiceImpl::FailQueries(grpc::ServerContext* context,
                                            const v1::FailQueriesRequest* request,
                                            v1::FailQueriesResponse* response) {
  return Serve("FailQueries", context, [&]() -> Status {
    if (static_cast<uint32_t>(request->failures_size()) > options_.max_labels) {
      return ResourceExhaustedError("failures: at most " + std::to_string(options_.max_labels));
    }
    AR3L_RETURN_IF_ERROR(CheckLabelerId(request->labeler_id()));
    for (int i = 0; i < request->failures_size(); ++i) {
      const v1::QueryFailure& failure = request->failures(i);
      auto query = manager_->FailQuery(failure.query_id(), failure.reason(),
                                       /*count_attempt=*/!request->release());
      v1::FailQueriesResponse::Item* item = response->add_items();
      if (query.ok()) {
        item->set_status(QueryStatusToProto(query->status));
      } else {
        const Status named = query.status().WithPrefix("failures[" + std::to_string(i) + "]");
        item->mutable_error()->set_code(static_cast<int32_t>(named.code()));
        item->mutable_error()->set_message(named.message());
      }
    }
    return Status::Ok();
  });
}

grpc::Status RewardServiceImpl::GetModelInfo(grpc::ServerContext* context,
                                             const v1::GetModelInfoRequest* request,
                                             v1::ModelInfo* response) {
  return Serve("GetModelInfo", context, [&]() -> Status {
    AR3L_RETURN_IF_ERROR(RequireSessionId(request->session_id()));
    AR3L_ASSIGN_OR_RETURN(const auto session, manager_->Get(request->session_id()));
    FillModelInfo(*session, response);
    return Status::Ok();
  });
}

grpc::Status RewardServiceImpl::Train(grpc::ServerContext* context, const v1::TrainRequest* request,
                                      v1::ModelInfo* response) {
  return Serve("Train", context, [&]() -> Status {
    AR3L_RETURN_IF_ERROR(RequireSessionId(request->session_id()));
    AR3L_ASSIGN_OR_RETURN(const auto session, manager_->Get(request->session_id()));
    const uint32_t updates = request->updates();
    if (updates < 1 || updates > 100000)
      return InvalidArgumentError("updates: must be in 1..100000");
    // Stops between updates when the client gives up or the shutdown grace period ends,
    // keeping the updates run (a maximum Train can take an hour).
    auto metrics = session->TrainNow(
        static_cast<int>(updates), [&] { return calls_.work_stopped() || context->IsCancelled(); });
    if (metrics.status().code() == StatusCode::kCancelled && calls_.work_stopped())
      return UnavailableError("server shutting down: " + metrics.status().message());
    AR3L_RETURN_IF_ERROR(metrics.status());
    FillModelInfo(*session, response);
    return Status::Ok();
  });
}

grpc::Status RewardServiceImpl::ExportCheckpoint(grpc::ServerContext* context,
                                                 const v1::ExportCheckpointRequest* request,
                                                 v1::Checkpoint* response) {
  return Serve("ExportCheckpoint", context, [&]() -> Status {
    AR3L_RETURN_IF_ERROR(RequireSessionId(request->session_id()));
    AR3L_ASSIGN_OR_RETURN(const auto session, manager_->Get(request->session_id()));
    response->set_session_id(request->session_id());
    const auto models = session->models();
    if (request->has_version()) {
      AR3L_ASSIGN_OR_RETURN(const storage::Checkpoint stored,
                            manager_->LoadCheckpoint(request->session_id(),
                                                     static_cast<int64_t>(request->version())));
      CheckpointToProto(stored, models->config().ArchitectureKey(), response);
      return Status::Ok();
    }
    AR3L_ASSIGN_OR_RETURN(std::string bytes, models->Serialize());
    CheckpointToProto(*models, std::move(bytes), SystemNowMs(), response);
    return Status::Ok();
  });
}

grpc::Status RewardServiceImpl::ImportCheckpoint(grpc::ServerContext* context,
                                                 const v1::Checkpoint* request,
                                                 v1::ModelInfo* response) {
  return Serve("ImportCheckpoint", context, [&]() -> Status {
    AR3L_RETURN_IF_ERROR(RequireSessionId(request->session_id()));
    AR3L_ASSIGN_OR_RETURN(const auto session, manager_->Get(request->session_id()));
    AR3L_RETURN_IF_ERROR(session->ImportCheckpoint(request->data()).status());
    FillModelInfo(*session, response);
    return Status::Ok();
  });
}

grpc::Status RewardServiceImpl::GetStats(grpc::ServerContext* context,
                                         const v1::GetStatsRequest* request, v1::Stats* response) {
  return Serve("GetStats", context, [&]() -> Status {
    response->set_server_start_unix_ms(start_unix_ms_);
    response->set_server_version(options_.server_version);
    std::vector<std::shared_ptr<Session>> sessions;
    if (request->session_id().empty()) {
      sessions = manager_->List();  // server-wide: sums over every session
    } else {
      AR3L_ASSIGN_OR_RETURN(auto session, manager_->Get(request->session_id()));
      sessions.push_back(std::move(session));
      response->set_session_id(request->session_id());
      const auto models = sessions.front()->models();
      response->set_model_version(models->version());
      MetricsToProto(models->metrics(), response->mutable_training());
    }
    response->set_sessions(static_cast<uint32_t>(sessions.size()));
    for (const auto& session : sessions) {
      const SessionCounters counters = session->counters();
      AddCounters(CountersToProto(counters, IfRead(manager_->CountQueries(session->id()))),
                  response->mutable_counters());
      AddReplay(counters, session->settings(), response->mutable_replay());
    }
    return Status::Ok();
  });
}

}  // namespace ar3l::reward::server

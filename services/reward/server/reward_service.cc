#include "services/reward/server/reward_service.h"

#include <google/protobuf/descriptor.h>
#include <grpc/grpc.h>
#include <grpcpp/support/method_handler.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <deque>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>
#include <thread>

#include "services/reward/engine/batch_input.h"
#include "services/reward/server/convert.h"
#include "services/server_support/grpc_support.h"
#include "services/server_support/proto_image.h"

namespace ar3l::reward::server {
namespace {

using Clock = std::chrono::steady_clock;

// What a call refused or ended by shutdown is answered, with UNAVAILABLE.
constexpr char kShuttingDown[] = "server is shutting down";

const char* CodeName(grpc::StatusCode code) {
  return StatusCodeName(static_cast<StatusCode>(code));
}

// Constant-time comparison, so a wrong token's timing says nothing about the right one.
Status RequireSessionId(const std::string& id) {
  return id.empty() ? InvalidArgumentError("session_id: must not be empty") : Status::Ok();
}

// LeaseQueries' and FailQueries' labeler_id: at most 256 bytes, as every id.
Status CheckLabelerId(const std::string& labeler_id) {
  if (labeler_id.size() <= kMaxIdBytes) return Status::Ok();
  return InvalidArgumentError("labeler_id: " + std::to_string(labeler_id.size()) +
                              " bytes; at most " + std::to_string(kMaxIdBytes));
}

void QueryToProto(const storage::LeasedQuery& leased, v1::Query* out) {
  out->set_id(leased.query.id);
  out->set_session_id(leased.query.session_id);
  out->set_goal(leased.goal);
  FrameToProto(leased.first, out->mutable_first());
  FrameToProto(leased.second, out->mutable_second());
  if (leased.first.frame.ground_truth)
    out->set_ground_truth_first(*leased.first.frame.ground_truth);
  if (leased.second.frame.ground_truth)
    out->set_ground_truth_second(*leased.second.frame.ground_truth);
  if (leased.query.lease_deadline_unix_ms) {
    out->set_lease_deadline_unix_ms(*leased.query.lease_deadline_unix_ms);
  }
  out->set_attempts(static_cast<uint32_t>(leased.query.attempts));
  out->set_status(v1::Query::LEASED);
}

v1::Query::Status StatusToProto(storage::QueryStatus status) {
  switch (status) {
    case storage::QueryStatus::kPending: return v1::Query::PENDING;
    case storage::QueryStatus::kLeased: return v1::Query::LEASED;
    case storage::QueryStatus::kLabelled: return v1::Query::LABELLED;
    case storage::QueryStatus::kFailed: return v1::Query::FAILED;
  }
  return v1::Query::STATUS_UNSPECIFIED;
}

// `where` ("labels[3]") in front of a reason about the item itself: "labels[3].label: ..."
// when the reason starts with a field path, else "labels[3]: unknown query id 7".
std::string ItemReason(const std::string& where, const std::string& reason) {
  size_t end = 0;
  while (end < reason.size() && (std::islower(static_cast<unsigned char>(reason[end])) ||
                                 reason[end] == '_' || reason[end] == '.')) {
    ++end;
  }
  const bool field_path = end > 0 && reason.compare(end, 2, ": ") == 0;
  return where + (field_path ? "." : ": ") + reason;
}

// One response item per request item, in order; returns how many got a reward. Engine errors
// name the field and get the item's index in front.
uint64_t FillItems(const ObservationViews& views,
                   const std::vector<StatusOr<RewardValues>>& results,
                   google::protobuf::RepeatedPtrField<v1::ComputeRewardsResponse::Item>* items) {
  const size_t count = views.invalid.size();
  std::vector<const StatusOr<RewardValues>*> by_item(count, nullptr);
  for (size_t j = 0; j < results.size(); ++j) by_item[views.position[j]] = &results[j];
  uint64_t ok = 0;
  items->Reserve(static_cast<int>(count));
  for (size_t i = 0; i < count; ++i) {
    v1::ComputeRewardsResponse::Item* item = items->Add();
    const std::optional<Status>& invalid = views.invalid[i];
    const Status status = invalid ? *invalid : by_item[i]->status();
    if (!status.ok()) {
      item->mutable_error()->set_code(static_cast<int32_t>(status.code()));
      item->mutable_error()->set_message(invalid ? status.message()
                                                 : "observations[" + std::to_string(i) + "]." +
                                                       status.message());
      continue;
    }
    RewardToProto(by_item[i]->value(), item->mutable_reward());
    ++ok;
  }
  return ok;
}

}  // namespace

RewardServiceImpl::RewardServiceImpl(SessionManager* manager, MetricsRegistry* metrics,
                                     ServiceOptions options)
    : manager_(manager),
      metrics_(metrics),
      options_(std::move(options)),
      start_unix_ms_(SystemNowMs()) {
  // StreamRewards and RelabelRewards with raw messages (see StreamRewardsRaw). The generated
  // Service registers its methods in proto order, which is the descriptor's method index.
  auto index_of = [](const char* name) {
    const google::protobuf::MethodDescriptor* method =
        google::protobuf::DescriptorPool::generated_pool()->FindMethodByName(name);
    if (method == nullptr) throw std::logic_error(std::string(name) + " not found");
    return method->index();
  };
  MarkMethodStreamed(
      index_of("ar3l.v1.RewardService.StreamRewards"),
      new grpc::internal::BidiStreamingHandler<RewardServiceImpl, grpc::ByteBuffer,
                                               v1::ComputeRewardsResponse>(
          [](RewardServiceImpl* service, grpc::ServerContext* context, RawRewardStream* stream) {
            return service->StreamRewardsRaw(context, stream);
          },
          this));
  MarkMethodStreamed(
      index_of("ar3l.v1.RewardService.RelabelRewards"),
      new grpc::internal::BidiStreamingHandler<RewardServiceImpl, grpc::ByteBuffer,
                                               v1::RelabelRewardsResponse>(
          [](RewardServiceImpl* service, grpc::ServerContext* context, RawRelabelStream* stream) {
            return service->RelabelRewardsRaw(context, stream);
          },
          this));
  RegisterMetrics();
}

void RewardServiceImpl::RegisterMetrics() {
  if (metrics_ == nullptr) return;
  auto requests = metrics_->AddCounter("ar3l_requests_total", "RPCs by method and status code.",
                                       {"rpc", "code"});
  auto latency = metrics_->AddHistogram("ar3l_request_duration_seconds", "RPC latency.",
                                        *ExponentialBuckets(0.0001, 2, 17), {"rpc"});
  auto frames = metrics_->AddCounter("ar3l_frames_total", "Observations rewarded.");
  auto frame_errors = metrics_->AddCounter("ar3l_frame_errors_total", "Observations rejected.");
  auto relabel_frames =
      metrics_->AddCounter("ar3l_relabel_frames_total", "Observations rewarded by RelabelRewards.");
  auto labels =
      metrics_->AddCounter("ar3l_labels_total", "Labels ingested by outcome.", {"outcome"});
  if (requests.ok()) requests_ = *requests;
  if (latency.ok()) latency_ = *latency;
  if (frames.ok()) frames_ = &(*frames)->WithLabels({});
  if (frame_errors.ok()) frame_errors_ = &(*frame_errors)->WithLabels({});
  if (relabel_frames.ok()) relabel_frames_ = &(*relabel_frames)->WithLabels({});
  if (labels.ok()) labels_ = *labels;
  storage::Database* db = manager_->db();
  (void)metrics_->AddCallbackFamily(MetricType::kGauge, "ar3l_queries", "Queries by status.",
                                    {"status"}, [db] {
                                      std::vector<LabeledValue> out;
                                      auto counts = db->queries().CountAllByStatus();
                                      if (!counts.ok()) return out;
                                      out.push_back({{"pending"}, double(counts->pending)});
                                      out.push_back({{"leased"}, double(counts->leased)});
                                      out.push_back({{"labelled"}, double(counts->labelled)});
                                      out.push_back({{"failed"}, double(counts->failed)});
                                      return out;
                                    });
  SessionManager* manager = manager_;
  // One value per session, read when scraped.
  auto per_session = [this, manager](MetricType type, const char* name, const char* help,
                                     double (*value)(const Session&)) {
    (void)metrics_->AddCallbackFamily(type, name, help, {"session"}, [manager, value] {
      std::vector<LabeledValue> out;
      for (const auto& s : manager->List()) out.push_back({{s->id()}, value(*s)});
      return out;
    });
  };
  per_session(MetricType::kGauge, "ar3l_model_version", "Model version served, by session.",
              [](const Session& s) { return double(s.models()->version()); });
  (void)metrics_->AddCallbackFamily(MetricType::kGauge, "ar3l_training_loss",
                                    "Mean training loss of the last round.", {"session", "model"},
                                    [manager] {
                                      std::vector<LabeledValue> out;
                                      for (const auto& s : manager->List()) {
                                        const TrainingMetrics m = s->models()->metrics();
                                        out.push_back({{s->id(), "absolute"}, m.absolute_loss});
                                        out.push_back({{s->id(), "relative"}, m.relative_loss});
                                      }
                                      return out;
                                    });
  (void)metrics_->AddCallbackFamily(MetricType::kGauge, "ar3l_training_accuracy",
                                    "Training pair accuracy of the last round.",
                                    {"session", "model"}, [manager] {
                                      std::vector<LabeledValue> out;
                                      for (const auto& s : manager->List()) {
                                        const TrainingMetrics m = s->models()->metrics();
                                        out.push_back({{s->id(), "absolute"}, m.absolute_accuracy});
                                        out.push_back({{s->id(), "relative"}, m.relative_accuracy});
                                      }
                                      return out;
                                    });
  per_session(MetricType::kCounter, "ar3l_train_updates_dropped_total",
              "Scheduled online updates dropped because training fell too far behind.",
              [](const Session& s) { return double(s.counters().train_updates_dropped); });
  per_session(MetricType::kCounter, "ar3l_labels_used", "Labels in each session's training set.",
              [](const Session& s) { return double(s.counters().labels_loaded); });
}

template <typename Body>
grpc::Status RewardServiceImpl::Serve(const char* rpc, grpc::ServerContext* context, Body body,
                                      bool counts_work_per_message) {
  const auto start = Clock::now();
  grpc::Status result;
  result = CheckBearerToken(*context, options_.auth_token);
  CallScope call(this, context, /*stream=*/counts_work_per_message,
                 /*stops_early=*/std::strcmp(rpc, "Train") == 0);
  std::optional<WorkScope> work;
  if (!counts_work_per_message) work.emplace(this);
  if (result.ok() && draining()) {  // a new call, stream or not
    result = ToGrpcStatus(Refuse());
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
  } else if (result.error_code() == grpc::StatusCode::CANCELLED && draining()) {
    // Work the engine gave up because the server stops: shutdown, not the client's cancel.
    result = grpc::Status(grpc::StatusCode::UNAVAILABLE,
                          std::string(kShuttingDown) + ": " + result.error_message());
  }
  if (requests_) requests_->WithLabels({rpc, CodeName(result.error_code())}).Increment();
  if (latency_) {
    latency_->WithLabels({rpc}).Observe(
        std::chrono::duration<double>(Clock::now() - start).count());
  }
  return result;
}

Status RewardServiceImpl::FillSession(const Session& session, v1::Session* out) {
  out->set_id(session.id());
  *out->mutable_config() = SettingsToProto(session.settings());
  out->set_model_version(session.models()->version());
  auto row = manager_->db()->sessions().Get(session.id());
  if (row.ok()) out->set_created_unix_ms(row->created_unix_ms);
  const SessionCounters c = session.counters();
  v1::Counters* counters = out->mutable_counters();
  counters->set_frames(c.frames);
  counters->set_frame_errors(c.frame_errors);
  counters->set_env_steps(c.env_steps);
  counters->set_queries_sampled(c.queries_sampled);
  counters->set_train_updates(c.train_updates);
  counters->set_train_updates_dropped(c.train_updates_dropped);
  counters->set_env_reward_sum(c.env_reward_sum);
  counters->set_env_reward_frames(c.env_reward_frames);
  counters->set_labels(c.labels_stored);
  counters->set_labels_duplicate(c.labels_duplicate);
  counters->set_labels_rejected(c.labels_rejected);
  counters->set_relabel_calls(c.relabel_calls);
  counters->set_relabel_frames(c.relabel_frames);
  counters->set_relabel_frame_errors(c.relabel_frame_errors);
  auto queries = manager_->db()->queries().CountByStatus(session.id());
  if (queries.ok()) {
    counters->set_queries_pending(queries->pending);
    counters->set_queries_leased(queries->leased);
    counters->set_queries_labelled(queries->labelled);
    counters->set_queries_failed(queries->failed);
  }
  return Status::Ok();
}

Status RewardServiceImpl::FillModelInfo(const Session& session, v1::ModelInfo* out) {
  const auto models = session.models();
  out->set_session_id(session.id());
  out->set_model_version(models->version());
  MetricsToProto(models->metrics(), out->mutable_metrics());
  auto labels = manager_->db()->labels().CountForSession(session.id());
  if (labels.ok()) out->set_labels_total(static_cast<uint64_t>(*labels));
  auto versions = manager_->db()->checkpoints().ListVersions(session.id());
  if (versions.ok() && !versions->empty()) {
    out->set_latest_checkpoint_version(static_cast<uint64_t>(versions->back().version));
  }
  out->set_architecture(models->config().ArchitectureKey());
  return Status::Ok();
}

grpc::Status RewardServiceImpl::CreateSession(grpc::ServerContext* context,
                                              const v1::CreateSessionRequest* request,
                                              v1::Session* response) {
  return Serve("CreateSession", context, [&]() -> Status {
    auto settings = SettingsFromProto(request->config());
    if (!settings.ok()) return settings.status();
    auto session = manager_->Create(request->session_id(), *settings);
    if (!session.ok()) return session.status();
    return FillSession(**session, response);
  });
}

grpc::Status RewardServiceImpl::GetSession(grpc::ServerContext* context,
                                           const v1::GetSessionRequest* request,
                                           v1::Session* response) {
  return Serve("GetSession", context, [&]() -> Status {
    AR3L_RETURN_IF_ERROR(RequireSessionId(request->session_id()));
    auto session = manager_->Get(request->session_id());
    if (!session.ok()) return session.status();
    return FillSession(**session, response);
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
      AR3L_RETURN_IF_ERROR(FillSession(*session, response->add_sessions()));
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

Status RewardServiceImpl::StartCompute(ComputeCall* call) {
  const v1::ComputeRewardsRequest& request = *call->request;
  AR3L_RETURN_IF_ERROR(RequireSessionId(request.session_id()));
  if (static_cast<uint32_t>(request.observations_size()) > options_.max_observations) {
    return ResourceExhaustedError("observations: " + std::to_string(request.observations_size()) +
                                  " in one request, at most " +
                                  std::to_string(options_.max_observations));
  }
  auto session = manager_->Get(request.session_id());
  if (!session.ok()) return session.status();
  call->session = std::move(*session);
  call->views = ViewObservations(request.observations());
  const size_t rejected = request.observations_size() - call->views.usable.size();
  if (rejected != 0) call->session->CountFrameErrors(rejected);
  call->pending = call->session->Submit(call->views.usable);
  return Status::Ok();
}

void RewardServiceImpl::FinishCompute(ComputeCall* call, v1::ComputeRewardsResponse* response) {
  response->set_request_id(call->request->request_id());
  if (!call->status.ok()) {  // the whole request was refused
    response->mutable_error()->set_code(static_cast<int32_t>(call->status.code()));
    response->mutable_error()->set_message(call->status.message());
    return;
  }
  const auto results = call->session->Collect(std::move(call->pending));
  const uint64_t ok = FillItems(call->views, results, response->mutable_items());
  const size_t count = call->views.invalid.size();
  if (frames_) frames_->Increment(double(ok));
  if (frame_errors_) frame_errors_->Increment(double(count - ok));
}

grpc::Status RewardServiceImpl::ComputeRewards(grpc::ServerContext* context,
                                               const v1::ComputeRewardsRequest* request,
                                               v1::ComputeRewardsResponse* response) {
  return Serve("ComputeRewards", context, [&]() -> Status {
    ComputeCall call;
    call.request = request;
    Status status = StartCompute(&call);
    if (!status.ok()) return status;  // unary: a refused request is the call's status
    FinishCompute(&call, response);
    return Status::Ok();
  });
}

grpc::Status RewardServiceImpl::StreamRewardsRaw(grpc::ServerContext* context,
                                                 RawRewardStream* stream) {
  return Serve(
      "StreamRewards", context, [&] { return AnswerStream(stream); },
      /*counts_work_per_message=*/true);
}

Status RewardServiceImpl::AnswerStream(RawRewardStream* stream) {
  // This thread reads and submits; `answers` collects and writes, in request order. A client
  // with several requests in flight has the next one decoded while this one is in inference;
  // at most kStreamReadAhead wait for their answers (beyond that, gRPC flow control holds
  // the client back).
  constexpr size_t kStreamReadAhead = 4;
  std::mutex mutex;
  std::condition_variable changed;
  std::deque<std::unique_ptr<ComputeCall>> submitted;
  bool reads_done = false;
  std::thread answers([&] {
    bool client_gone = false;
    for (;;) {
      std::unique_ptr<ComputeCall> call;
      {
        std::unique_lock<std::mutex> lock(mutex);
        changed.wait(lock, [&] { return reads_done || !submitted.empty(); });
        if (submitted.empty()) return;
        call = std::move(submitted.front());
        submitted.pop_front();
      }
      changed.notify_all();
      v1::ComputeRewardsResponse response;
      try {
        FinishCompute(call.get(), &response);  // always: every Submit is collected
      } catch (const std::exception& e) {      // a bug answers this request, not the process
        response.Clear();
        response.set_request_id(call->request->request_id());
        response.mutable_error()->set_code(static_cast<int32_t>(StatusCode::kInternal));
        response.mutable_error()->set_message(std::string("StreamRewards: ") + e.what());
      }
      if (latency_) {
        latency_->WithLabels({"StreamRewards.message"})
            .Observe(std::chrono::duration<double>(Clock::now() - call->start).count());
      }
      if (!client_gone && !stream->Write(response)) client_gone = true;
      call.reset();  // ends its WorkScope once answered
    }
  });
  auto finish_reading = [&] {
    {
      std::lock_guard<std::mutex> lock(mutex);
      reads_done = true;
    }
    changed.notify_all();
    answers.join();
  };
  Status unparseable;
  try {
    for (uint64_t index = 0;; ++index) {
      grpc::ByteBuffer message;
      if (!stream->Read(&message)) break;  // half-closed (or gone): every request was read
      auto call = std::make_unique<ComputeCall>();
      const grpc::Status parsed = grpc::SerializationTraits<v1::ComputeRewardsRequest>::Deserialize(
          &message, &call->owned_request);
      if (!parsed.ok()) {
        // Its request_id is unknown and so is what the client expects for it: the stream
        // ends here, with an error rather than OK, after the requests before it are answered.
        unparseable = InvalidArgumentError(
            "requests[" + std::to_string(index) + "]: not a parseable ComputeRewardsRequest" +
            (parsed.error_message().empty() ? "" : " (" + parsed.error_message() + ")") +
            "; it and the messages after it are not answered");
        break;
      }
      call->work.emplace(this);
      call->request = &call->owned_request;
      call->start = Clock::now();
      // A bad request that parses does not end the stream, nor does shutdown: it answers the
      // requests still arriving UNAVAILABLE until the server ends the call.
      call->status = draining() ? Refuse() : StartCompute(call.get());
      std::unique_lock<std::mutex> lock(mutex);
      changed.wait(lock, [&] { return submitted.size() < kStreamReadAhead; });
      submitted.push_back(std::move(call));
      lock.unlock();
      changed.notify_all();
    }
  } catch (...) {
    finish_reading();
    throw;
  }
  finish_reading();
  return unparseable;
}

grpc::Status RewardServiceImpl::RelabelRewardsRaw(grpc::ServerContext* context,
                                                  RawRelabelStream* stream) {
  return Serve(
      "RelabelRewards", context, [&] { return AnswerRelabel(stream); },
      /*counts_work_per_message=*/true);
}

Status RewardServiceImpl::AnswerRelabel(RawRelabelStream* stream) {
  std::shared_ptr<Session> session;
  std::unique_ptr<Relabeler> relabeler;
  uint64_t call_frames = 0;
  v1::RelabelRewardsRequest request;
  grpc::ByteBuffer message;
  for (uint64_t index = 0; stream->Read(&message); ++index) {
    WorkScope work(this);
    const auto start = Clock::now();
    const std::string where = "requests[" + std::to_string(index) + "]";
    // As for StreamRewards: a message that does not parse ends the call with an error, never
    // OK with fewer responses than messages.
    const grpc::Status parsed =
        grpc::SerializationTraits<v1::RelabelRewardsRequest>::Deserialize(&message, &request);
    if (!parsed.ok()) {
      return InvalidArgumentError(
          where + ": not a parseable RelabelRewardsRequest" +
          (parsed.error_message().empty() ? "" : " (" + parsed.error_message() + ")") +
          "; it and the messages after it are not answered");
    }
    if (draining()) return Refuse();
    if (relabeler == nullptr) {
      if (request.session_id().empty()) {
        return InvalidArgumentError(where + ".session_id: must not be empty");
      }
      auto found = manager_->Get(request.session_id());
      if (!found.ok()) return found.status();
      session = std::move(*found);
      auto started = session->StartRelabel(
          request.has_min_model_version() ? std::optional<uint64_t>(request.min_model_version())
                                          : std::nullopt);
      if (!started.ok()) return started.status();
      relabeler = std::move(*started);
    } else {
      if (!request.session_id().empty() && request.session_id() != session->id()) {
        return InvalidArgumentError(where + ".session_id: '" + request.session_id() +
                                    "' differs from the call's session '" + session->id() +
                                    "' (one call relabels one session)");
      }
      if (request.has_min_model_version()) {
        return InvalidArgumentError(where +
                                    ".min_model_version: only the first message may set it");
      }
    }
    const auto observations = static_cast<uint64_t>(request.observations_size());
    if (observations > options_.max_observations) {
      return ResourceExhaustedError(where + ".observations: " + std::to_string(observations) +
                                    " in one message, at most " +
                                    std::to_string(options_.max_observations));
    }
    call_frames += observations;
    if (call_frames > options_.max_relabel_frames) {
      return ResourceExhaustedError(where + ".observations: the call reached " +
                                    std::to_string(call_frames) + " frames, at most " +
                                    std::to_string(options_.max_relabel_frames) +
                                    " per RelabelRewards call (start another call)");
    }
    const ObservationViews views = ViewObservations(request.observations());
    const std::vector<StatusOr<RewardValues>> results = relabeler->Rewards(views.usable);
    if (views.usable.size() != views.invalid.size()) {
      relabeler->CountRejected(views.invalid.size() - views.usable.size());
    }
    v1::RelabelRewardsResponse response;
    response.set_request_id(request.request_id());
    response.set_model_version(relabeler->model_version());
    const uint64_t ok = FillItems(views, results, response.mutable_items());
    if (relabel_frames_) relabel_frames_->Increment(double(ok));
    if (latency_) {
      latency_->WithLabels({"RelabelRewards.message"})
          .Observe(std::chrono::duration<double>(Clock::now() - start).count());
    }
    if (!stream->Write(response)) return Status::Ok();  // the client is gone
  }
  return Status::Ok();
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
    const auto deadline = Clock::now() + std::chrono::milliseconds(request->max_wait_ms());
    for (;;) {
      auto leased = manager_->Lease(session_id, max_queries, lease_ms, request->labeler_id());
      if (!leased.ok()) return leased.status();
      for (const auto& query : *leased) QueryToProto(query, response->add_queries());
      if (!leased->empty() || Clock::now() >= deadline || context->IsCancelled() || draining())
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
    std::vector<storage::LabelSubmission> submissions;
    std::vector<size_t> position;
    std::vector<std::string> early(request->labels_size());
    for (int i = 0; i < request->labels_size(); ++i) {
      auto submission =
          SubmissionFromProto(request->labels(i), "labels[" + std::to_string(i) + "]");
      if (!submission.ok()) {
        early[i] = submission.status().message();
        continue;
      }
      submissions.push_back(std::move(*submission));
      position.push_back(i);
    }
    auto outcomes = manager_->Ingest(submissions);
    if (!outcomes.ok()) return outcomes.status();
    for (int i = 0; i < request->labels_size(); ++i) response->add_items();
    for (int i = 0; i < request->labels_size(); ++i) {
      if (early[i].empty()) continue;
      response->mutable_items(i)->set_outcome(v1::IngestLabelsResponse::Item::REJECTED);
      response->mutable_items(i)->set_reason(early[i]);
    }
    for (size_t j = 0; j < outcomes->size(); ++j) {
      const storage::LabelOutcome& outcome = (*outcomes)[j];
      v1::IngestLabelsResponse::Item* item = response->mutable_items(static_cast<int>(position[j]));
      using Kind = storage::LabelOutcome::Kind;
      item->set_outcome(outcome.kind == Kind::kAccepted ? v1::IngestLabelsResponse::Item::ACCEPTED
                        : outcome.kind == Kind::kDuplicate
                            ? v1::IngestLabelsResponse::Item::DUPLICATE
                            : v1::IngestLabelsResponse::Item::REJECTED);
      // The engine and storage name the problem; the item's place in this request names the
      // item (they see only the items that got past the checks above).
      if (outcome.kind == Kind::kRejected) {
        item->set_reason(ItemReason("labels[" + std::to_string(position[j]) + "]", outcome.reason));
      }
      item->set_label_id(outcome.label_id);
    }
    if (labels_) {
      for (const auto& item : response->items()) {
        labels_->WithLabels({v1::IngestLabelsResponse::Item::Outcome_Name(item.outcome())})
            .Increment();
      }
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
      auto query =
          manager_->db()->queries().Fail(failure.query_id(), failure.reason(), SystemNowMs(),
                                         /*count_attempt=*/!request->release());
      v1::FailQueriesResponse::Item* item = response->add_items();
      if (query.ok()) {
        item->set_status(StatusToProto(query->status));
      } else {
        item->mutable_error()->set_code(static_cast<int32_t>(query.status().code()));
        item->mutable_error()->set_message("failures[" + std::to_string(i) +
                                           "]: " + query.status().message());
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
    auto session = manager_->Get(request->session_id());
    if (!session.ok()) return session.status();
    return FillModelInfo(**session, response);
  });
}

grpc::Status RewardServiceImpl::Train(grpc::ServerContext* context, const v1::TrainRequest* request,
                                      v1::ModelInfo* response) {
  return Serve("Train", context, [&]() -> Status {
    AR3L_RETURN_IF_ERROR(RequireSessionId(request->session_id()));
    auto session = manager_->Get(request->session_id());
    if (!session.ok()) return session.status();
    const uint32_t updates = request->updates();
    if (updates < 1 || updates > 100000)
      return InvalidArgumentError("updates: must be in 1..100000");
    // Stops between updates when the client gives up or the shutdown grace period ends,
    // keeping the updates run (a maximum Train can take an hour).
    auto metrics = (*session)->TrainNow(
        static_cast<int>(updates), [&] { return work_stopped_.load() || context->IsCancelled(); });
    if (metrics.status().code() == StatusCode::kCancelled && work_stopped_.load())
      return UnavailableError("server shutting down: " + metrics.status().message());
    if (!metrics.ok()) return metrics.status();
    return FillModelInfo(**session, response);
  });
}

grpc::Status RewardServiceImpl::ExportCheckpoint(grpc::ServerContext* context,
                                                 const v1::ExportCheckpointRequest* request,
                                                 v1::Checkpoint* response) {
  return Serve("ExportCheckpoint", context, [&]() -> Status {
    AR3L_RETURN_IF_ERROR(RequireSessionId(request->session_id()));
    auto session = manager_->Get(request->session_id());
    if (!session.ok()) return session.status();
    response->set_session_id(request->session_id());
    if (request->has_version()) {
      auto stored = manager_->db()->checkpoints().Load(request->session_id(),
                                                       static_cast<int64_t>(request->version()));
      if (!stored.ok()) return stored.status();
      response->set_version(static_cast<uint64_t>(stored->version));
      response->set_data(stored->blob);
      response->set_created_unix_ms(stored->created_unix_ms);
      response->set_architecture((*session)->models()->config().ArchitectureKey());
      return Status::Ok();
    }
    const auto models = (*session)->models();
    auto bytes = models->Serialize();
    if (!bytes.ok()) return bytes.status();
    response->set_version(models->version());
    response->set_data(std::move(*bytes));
    MetricsToProto(models->metrics(), response->mutable_metrics());
    response->set_architecture(models->config().ArchitectureKey());
    response->set_created_unix_ms(SystemNowMs());
    return Status::Ok();
  });
}

grpc::Status RewardServiceImpl::ImportCheckpoint(grpc::ServerContext* context,
                                                 const v1::Checkpoint* request,
                                                 v1::ModelInfo* response) {
  return Serve("ImportCheckpoint", context, [&]() -> Status {
    AR3L_RETURN_IF_ERROR(RequireSessionId(request->session_id()));
    auto session = manager_->Get(request->session_id());
    if (!session.ok()) return session.status();
    auto version = (*session)->ImportCheckpoint(request->data());
    if (!version.ok()) return version.status();
    return FillModelInfo(**session, response);
  });
}

namespace {

void AddCounters(const v1::Counters& from, v1::Counters* to) {
  to->set_frames(to->frames() + from.frames());
  to->set_frame_errors(to->frame_errors() + from.frame_errors());
  to->set_env_steps(to->env_steps() + from.env_steps());
  to->set_queries_sampled(to->queries_sampled() + from.queries_sampled());
  to->set_queries_pending(to->queries_pending() + from.queries_pending());
  to->set_queries_leased(to->queries_leased() + from.queries_leased());
  to->set_queries_labelled(to->queries_labelled() + from.queries_labelled());
  to->set_queries_failed(to->queries_failed() + from.queries_failed());
  to->set_labels(to->labels() + from.labels());
  to->set_labels_duplicate(to->labels_duplicate() + from.labels_duplicate());
  to->set_labels_rejected(to->labels_rejected() + from.labels_rejected());
  to->set_train_updates(to->train_updates() + from.train_updates());
  to->set_train_updates_dropped(to->train_updates_dropped() + from.train_updates_dropped());
  to->set_env_reward_sum(to->env_reward_sum() + from.env_reward_sum());
  to->set_env_reward_frames(to->env_reward_frames() + from.env_reward_frames());
  to->set_relabel_calls(to->relabel_calls() + from.relabel_calls());
  to->set_relabel_frames(to->relabel_frames() + from.relabel_frames());
  to->set_relabel_frame_errors(to->relabel_frame_errors() + from.relabel_frame_errors());
}

void AddReplay(const Session& session, v1::ReplayUsage* replay) {
  const SessionCounters c = session.counters();
  replay->set_episodes(replay->episodes() + c.replay_episodes);
  replay->set_frames(replay->frames() + c.replay_frames);
  replay->set_bytes(replay->bytes() + c.replay_bytes);
  replay->set_capacity_episodes(replay->capacity_episodes() + session.settings().replay_episodes);
  replay->set_capacity_bytes(replay->capacity_bytes() + session.settings().replay_bytes);
}

}  // namespace

grpc::Status RewardServiceImpl::GetStats(grpc::ServerContext* context,
                                         const v1::GetStatsRequest* request, v1::Stats* response) {
  return Serve("GetStats", context, [&]() -> Status {
    response->set_server_start_unix_ms(start_unix_ms_);
    response->set_server_version(options_.server_version);
    std::vector<std::shared_ptr<Session>> sessions;
    if (request->session_id().empty()) {
      sessions = manager_->List();  // server-wide: sums over every session
    } else {
      auto session = manager_->Get(request->session_id());
      if (!session.ok()) return session.status();
      sessions.push_back(std::move(*session));
      response->set_session_id(request->session_id());
      const auto models = sessions.front()->models();
      response->set_model_version(models->version());
      MetricsToProto(models->metrics(), response->mutable_training());
    }
    response->set_sessions(static_cast<uint32_t>(sessions.size()));
    for (const auto& session : sessions) {
      v1::Session filled;
      AR3L_RETURN_IF_ERROR(FillSession(*session, &filled));
      AddCounters(filled.counters(), response->mutable_counters());
      AddReplay(*session, response->mutable_replay());
    }
    return Status::Ok();
  });
}

RewardServiceImpl::WorkScope::WorkScope(RewardServiceImpl* service) : service_(service) {
  std::lock_guard<std::mutex> lock(service_->work_mutex_);
  ++service_->work_in_progress_;
}

RewardServiceImpl::WorkScope::~WorkScope() {
  std::lock_guard<std::mutex> lock(service_->work_mutex_);
  if (--service_->work_in_progress_ == 0) service_->work_done_.notify_all();
}

RewardServiceImpl::CallScope::CallScope(RewardServiceImpl* service, grpc::ServerContext* context,
                                        bool stream, bool stops_early)
    : service_(service) {
  std::lock_guard<std::mutex> lock(service_->calls_mutex_);
  open_ = service_->open_calls_.insert(service_->open_calls_.end(),
                                       OpenCall{context, stream, stops_early});
}

RewardServiceImpl::CallScope::~CallScope() {
  std::lock_guard<std::mutex> lock(service_->calls_mutex_);
  service_->open_calls_.erase(open_);
}

bool RewardServiceImpl::CallScope::ended() const {
  std::lock_guard<std::mutex> lock(service_->calls_mutex_);
  return open_->ended;
}

Status RewardServiceImpl::Refuse() {
  last_refusal_.store(Clock::now().time_since_epoch().count());
  return UnavailableError(kShuttingDown);
}

void RewardServiceImpl::BeginDrain() {
  last_refusal_.store(Clock::now().time_since_epoch().count());  // calls may be on the way
  draining_.store(true);
}

void RewardServiceImpl::StopWork() { work_stopped_.store(true); }

bool RewardServiceImpl::WaitForStoppingCalls(std::chrono::system_clock::time_point deadline) {
  for (;;) {
    {
      std::lock_guard<std::mutex> lock(calls_mutex_);
      if (std::none_of(open_calls_.begin(), open_calls_.end(),
                       [](const OpenCall& call) { return call.stops_early; })) {
        return true;
      }
    }
    if (std::chrono::system_clock::now() >= deadline) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
}

bool RewardServiceImpl::WaitUntilIdle(std::chrono::system_clock::time_point deadline) {
  std::unique_lock<std::mutex> lock(work_mutex_);
  return work_done_.wait_until(lock, deadline, [&] { return work_in_progress_ == 0; });
}

void RewardServiceImpl::EndOpenCalls(bool grace_expired) {
  std::lock_guard<std::mutex> lock(calls_mutex_);
  for (OpenCall& call : open_calls_) {
    if (call.ended || !(call.stream || grace_expired)) continue;
    if (call.stops_early && work_stopped_.load()) continue;  // it answers for itself
    call.ended = true;
    // The transport sends this status at once; a Read the handler is blocked in returns false
    // and the handler ends as at a half-close (its own status is then dropped). A registered
    // call's context is alive: CallScope unregisters it under this lock before it returns.
    grpc_call_cancel_with_status(call.context->c_call(), GRPC_STATUS_UNAVAILABLE, kShuttingDown,
                                 nullptr);
  }
}

void RewardServiceImpl::WaitUntilQuiet(std::chrono::milliseconds quiet,
                                       std::chrono::system_clock::time_point deadline) {
  for (;;) {
    const Clock::duration since =
        Clock::now().time_since_epoch() - Clock::duration(last_refusal_.load());
    const auto left = deadline - std::chrono::system_clock::now();
    if (since >= quiet || left <= left.zero()) return;
    std::this_thread::sleep_for(std::min<Clock::duration>(
        quiet - since, std::chrono::duration_cast<Clock::duration>(left)));
  }
}

}  // namespace ar3l::reward::server

#include "services/reward/server/reward_streams.h"

#include <google/protobuf/descriptor.h>
#include <grpcpp/support/method_handler.h>

#include <chrono>
#include <deque>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "common/mutex.h"
#include "services/reward/server/convert.h"
#include "services/reward/server/reward_service.h"

namespace ar3l::reward::server {
namespace {

using SteadyClock = std::chrono::steady_clock;

// ", it and the messages after it are not answered": a message that does not parse ends the
// call with an error rather than OK with fewer responses than messages.
Status Unparseable(uint64_t index, const char* type, const grpc::Status& parsed) {
  return InvalidArgumentError(
      "requests[" + std::to_string(index) + "]: not a parseable " + type +
      (parsed.error_message().empty() ? "" : " (" + parsed.error_message() + ")") +
      "; it and the messages after it are not answered");
}

// The requests of a stream between the reading thread and the answering one, in order, at
// most `capacity` at once.
template <typename T>
class BoundedQueue {
 public:
  explicit BoundedQueue(size_t capacity) : capacity_(capacity) {}
  // Waits for room.
  void Push(std::unique_ptr<T> item) {
    MutexLock lock(&mu_);
    while (items_.size() >= capacity_) changed_.Wait(&mu_);
    items_.push_back(std::move(item));
    changed_.SignalAll();
  }
  // The oldest item; null once Close has been called and every item taken.
  std::unique_ptr<T> Pop() {
    MutexLock lock(&mu_);
    while (!closed_ && items_.empty()) changed_.Wait(&mu_);
    if (items_.empty()) return nullptr;
    std::unique_ptr<T> item = std::move(items_.front());
    items_.pop_front();
    changed_.SignalAll();
    return item;
  }
  void Close() {
    MutexLock lock(&mu_);
    closed_ = true;
    changed_.SignalAll();
  }

 private:
  const size_t capacity_;
  Mutex mu_;
  CondVar changed_;
  std::deque<std::unique_ptr<T>> items_ AR3L_GUARDED_BY(mu_);
  bool closed_ AR3L_GUARDED_BY(mu_) = false;
};

}  // namespace

void RewardServiceImpl::InstallRawStreamHandlers() {
  // The generated Service registers its methods in proto order, which is the descriptor's
  // method index.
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
}

struct RewardStreams::ComputeCall {
  const v1::ComputeRewardsRequest* request = nullptr;  // the engine views its frames
  v1::ComputeRewardsRequest owned_request;             // a stream's message, read here
  SteadyClock::time_point start;
  Status status;  // a refusal of the whole request (then nothing was submitted)
  std::shared_ptr<Session> session;
  ObservationViews views;  // what the engine takes, and what was refused before it
  std::unique_ptr<Session::Pending> pending;
  std::optional<CallTracker::WorkScope> work;  // from read to answer: shutdown waits for it
};

RewardStreams::RewardStreams(SessionManager* manager, CallTracker* calls, ServiceMetrics* metrics,
                             Limits limits)
    : manager_(manager), calls_(calls), metrics_(metrics), limits_(limits) {}

Status RewardStreams::StartCompute(ComputeCall* call) {
  const v1::ComputeRewardsRequest& request = *call->request;
  AR3L_RETURN_IF_ERROR(RequireSessionId(request.session_id()));
  if (static_cast<uint32_t>(request.observations_size()) > limits_.max_observations) {
    return ResourceExhaustedError("observations: " + std::to_string(request.observations_size()) +
                                  " in one request, at most " +
                                  std::to_string(limits_.max_observations));
  }
  AR3L_ASSIGN_OR_RETURN(call->session, manager_->Get(request.session_id()));
  call->views = ViewObservations(request.observations());
  const size_t rejected = request.observations_size() - call->views.usable.size();
  if (rejected != 0) call->session->CountFrameErrors(rejected);
  call->pending = call->session->Submit(call->views.usable);
  return Status::Ok();
}

void RewardStreams::FinishCompute(ComputeCall* call, v1::ComputeRewardsResponse* response) {
  response->set_request_id(call->request->request_id());
  if (!call->status.ok()) {  // the whole request was refused
    response->mutable_error()->set_code(static_cast<int32_t>(call->status.code()));
    response->mutable_error()->set_message(call->status.message());
    return;
  }
  const auto results = call->session->Collect(std::move(call->pending));
  const uint64_t ok = ItemsToProto(call->views, results, response->mutable_items());
  metrics_->CountFrames(ok, call->views.invalid.size() - ok);
}

Status RewardStreams::Compute(const v1::ComputeRewardsRequest& request,
                              v1::ComputeRewardsResponse* response) {
  ComputeCall call;
  call.request = &request;
  AR3L_RETURN_IF_ERROR(StartCompute(&call));
  FinishCompute(&call, response);
  return Status::Ok();
}

Status RewardStreams::AnswerStream(RawRewardStream* stream) {
  // This thread reads and submits; `answers` collects and writes, in request order. A client
  // with several requests in flight has the next one decoded while this one is in inference;
  // at most kStreamReadAhead wait for their answers (beyond that, gRPC flow control holds
  // the client back).
  constexpr size_t kStreamReadAhead = 4;
  BoundedQueue<ComputeCall> submitted(kStreamReadAhead);
  std::thread answers([&] {
    bool client_gone = false;
    while (std::unique_ptr<ComputeCall> call = submitted.Pop()) {
      v1::ComputeRewardsResponse response;
      try {
        FinishCompute(call.get(), &response);  // always: every Submit is collected
      } catch (const std::exception& e) {      // a bug answers this request, not the process
        response.Clear();
        response.set_request_id(call->request->request_id());
        response.mutable_error()->set_code(static_cast<int32_t>(StatusCode::kInternal));
        response.mutable_error()->set_message(std::string("StreamRewards: ") + e.what());
      }
      metrics_->ObserveLatency("StreamRewards.message", call->start);
      if (!client_gone && !stream->Write(response)) client_gone = true;
      call.reset();  // ends its WorkScope once answered
    }
  });
  auto finish_reading = [&] {
    submitted.Close();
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
        // ends here, after the requests before it are answered.
        unparseable = Unparseable(index, "ComputeRewardsRequest", parsed);
        break;
      }
      call->work.emplace(calls_);
      call->request = &call->owned_request;
      call->start = SteadyClock::now();
      // A bad request that parses does not end the stream, nor does shutdown: it answers the
      // requests still arriving UNAVAILABLE until the server ends the call.
      call->status = calls_->draining() ? calls_->Refuse() : StartCompute(call.get());
      submitted.Push(std::move(call));
    }
  } catch (...) {
    finish_reading();
    throw;
  }
  finish_reading();
  return unparseable;
}

Status RewardStreams::AnswerRelabel(RawRelabelStream* stream) {
  std::shared_ptr<Session> session;
  std::unique_ptr<Relabeler> relabeler;
  uint64_t call_frames = 0;
  v1::RelabelRewardsRequest request;
  grpc::ByteBuffer message;
  for (uint64_t index = 0; stream->Read(&message); ++index) {
    CallTracker::WorkScope work(calls_);
    const auto start = SteadyClock::now();
    const std::string where = "requests[" + std::to_string(index) + "]";
    // As for StreamRewards: a message that does not parse ends the call with an error.
    const grpc::Status parsed =
        grpc::SerializationTraits<v1::RelabelRewardsRequest>::Deserialize(&message, &request);
    if (!parsed.ok()) return Unparseable(index, "RelabelRewardsRequest", parsed);
    if (calls_->draining()) return calls_->Refuse();
    if (relabeler == nullptr) {
      if (request.session_id().empty()) {
        return InvalidArgumentError(where + ".session_id: must not be empty");
      }
      AR3L_ASSIGN_OR_RETURN(session, manager_->Get(request.session_id()));
      AR3L_ASSIGN_OR_RETURN(
          relabeler,
          session->StartRelabel(request.has_min_model_version()
                                    ? std::optional<uint64_t>(request.min_model_version())
                                    : std::nullopt));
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
    if (observations > limits_.max_observations) {
      return ResourceExhaustedError(where + ".observations: " + std::to_string(observations) +
                                    " in one message, at most " +
                                    std::to_string(limits_.max_observations));
    }
    call_frames += observations;
    if (call_frames > limits_.max_relabel_frames) {
      return ResourceExhaustedError(where + ".observations: the call reached " +
                                    std::to_string(call_frames) + " frames, at most " +
                                    std::to_string(limits_.max_relabel_frames) +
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
    metrics_->CountRelabelFrames(ItemsToProto(views, results, response.mutable_items()));
    metrics_->ObserveLatency("RelabelRewards.message", start);
    if (!stream->Write(response)) return Status::Ok();  // the client is gone
  }
  return Status::Ok();
}

}  // namespace ar3l::reward::server

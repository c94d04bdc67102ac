#include "clients/cpp/reward_stream.h"

#include <grpcpp/client_context.h>
#include <grpcpp/support/sync_stream.h>

#include <deque>
#include <optional>
#include <utility>

#include "clients/cpp/internal.h"
#include "common/mutex.h"

namespace ar3l::client {
namespace {

Error FailedPrecondition(std::string message) {
  return Error{grpc::StatusCode::FAILED_PRECONDITION, std::move(message)};
}

v1::ComputeRewardsRequest MakeRequest(const std::string& session_id,
                                      std::vector<v1::Observation> observations) {
  v1::ComputeRewardsRequest request;
  request.set_session_id(session_id);
  request.mutable_observations()->Reserve(static_cast<int>(observations.size()));
  for (v1::Observation& observation : observations) {
    *request.add_observations() = std::move(observation);
  }
  return request;
}

}  // namespace

// Three locks, always taken in this order: write_mutex_ (Write, WritesDone), read_mutex_
// (Read, Finish), state_mutex_ (the bookkeeping). Send and Receive may thus run on two threads.
class RewardStream::Impl {
 public:
  Impl(std::shared_ptr<grpc::Channel> channel, v1::RewardService::Stub* stub,
       const std::string& bearer_token, std::string session_id, std::chrono::milliseconds deadline)
      : channel_(std::move(channel)), session_id_(std::move(session_id)) {
    internal::PrepareContext(&context_, bearer_token, deadline, session_id_);
    stream_ = stub->StreamRewards(&context_);
  }
  ~Impl() { (void)Close(); }

  const std::string& session_id() const { return session_id_; }

  Result<uint64_t> Send(v1::ComputeRewardsRequest request, bool assign_id);
  Result<RewardBatch> Receive();
  Result<void> Close();

  size_t outstanding() const {
    MutexLock lock(&state_mutex_);
    return pending_.size();
  }
  bool finished() const {
    MutexLock lock(&state_mutex_);
    return final_.has_value();
  }

 private:
  struct Pending {
    uint64_t request_id;
    int observations;
  };

  // Reads what is left, then the final status.
  void FinishLocked() AR3L_REQUIRES(read_mutex_);
  // The error to report once the stream is over.
  Error EndedError() const AR3L_REQUIRES(state_mutex_);

  std::shared_ptr<grpc::Channel> channel_;  // outlives the call
  const std::string session_id_;
  grpc::ClientContext context_;
  std::unique_ptr<grpc::ClientReaderWriter<v1::ComputeRewardsRequest, v1::ComputeRewardsResponse>>
      stream_;

  // stream_'s writes are write_mutex_'s, its reads read_mutex_'s.
  Mutex write_mutex_;
  Mutex read_mutex_ AR3L_ACQUIRED_AFTER(write_mutex_);
  mutable Mutex state_mutex_ AR3L_ACQUIRED_AFTER(read_mutex_);
  std::deque<Pending> pending_ AR3L_GUARDED_BY(state_mutex_);
  uint64_t next_request_id_ AR3L_GUARDED_BY(state_mutex_) = 0;
  bool writes_done_ AR3L_GUARDED_BY(state_mutex_) = false;
  bool reads_done_ AR3L_GUARDED_BY(read_mutex_) = false;
  std::optional<grpc::Status> final_ AR3L_GUARDED_BY(state_mutex_);
};

Result<uint64_t> RewardStream::Impl::Send(v1::ComputeRewardsRequest request, bool assign_id) {
  MutexLock write_lock(&write_mutex_);
  {
    MutexLock lock(&state_mutex_);
    if (final_) return EndedError();
    if (writes_done_) return FailedPrecondition("the stream is closed");
    if (assign_id) request.set_request_id(next_request_id_++);
    pending_.push_back({request.request_id(), request.observations_size()});
  }
  if (stream_->Write(request)) return request.request_id();
  // The call is over: its final status says why (a concurrent Receive gets there first).
  MutexLock read_lock(&read_mutex_);
  FinishLocked();
  MutexLock lock(&state_mutex_);
  return EndedError();
}

Result<RewardBatch> RewardStream::Impl::Receive() {
  MutexLock read_lock(&read_mutex_);
  Pending expected{};
  {
    MutexLock lock(&state_mutex_);
    if (final_) return EndedError();
    if (pending_.empty()) return FailedPrecondition("no request is waiting for its answer");
    expected = pending_.front();
  }
  v1::ComputeRewardsResponse response;
  if (!stream_->Read(&response)) {
    reads_done_ = true;
    FinishLocked();
    MutexLock lock(&state_mutex_);
    return EndedError();
  }
  {
    MutexLock lock(&state_mutex_);
    pending_.pop_front();
  }
  if (response.request_id() != expected.request_id) {
    return Error{grpc::StatusCode::INTERNAL,
                 "answer for request_id " + std::to_string(response.request_id()) + ", expected " +
                     std::to_string(expected.request_id)};
  }
  if (!response.has_error()) {
    if (auto error = internal::CheckItemCount(response.items_size(), expected.observations,
                                              "observations")) {
      return *error;
    }
  }
  return internal::ToRewardBatch(response);
}

Result<void> RewardStream::Impl::Close() {
  MutexLock write_lock(&write_mutex_);
  bool half_close = false;
  {
    MutexLock lock(&state_mutex_);
    half_close = !writes_done_ && !final_;
    writes_done_ = true;
  }
  if (half_close) (void)stream_->WritesDone();  // false: the call is over already
  MutexLock read_lock(&read_mutex_);
  FinishLocked();
  MutexLock lock(&state_mutex_);
  if (final_->ok()) return {};
  return Error::FromStatus(*final_);
}

void RewardStream::Impl::FinishLocked() {
  {
    MutexLock lock(&state_mutex_);
    if (final_) return;
  }
  if (!reads_done_) {
    v1::ComputeRewardsResponse dropped;
    while (stream_->Read(&dropped)) {
    }
    reads_done_ = true;
  }
  grpc::Status status = stream_->Finish();
  MutexLock lock(&state_mutex_);
  if (status.ok() && !pending_.empty() && !writes_done_) {
    status = grpc::Status(grpc::StatusCode::INTERNAL, "the server ended the stream with " +
                                                          std::to_string(pending_.size()) +
                                                          " requests unanswered");
  }
  pending_.clear();
  final_ = std::move(status);
}

Error RewardStream::Impl::EndedError() const {
  if (final_->ok()) return FailedPrecondition("the stream is closed");
  return Error::FromStatus(*final_);
}

// ---- RewardStream ----------------------------------------------------------------------------

RewardStream::RewardStream(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
RewardStream::RewardStream(RewardStream&&) noexcept = default;
RewardStream& RewardStream::operator=(RewardStream&&) noexcept = default;
RewardStream::~RewardStream() = default;

namespace {
const Error& MovedFrom() {
  static const Error error{grpc::StatusCode::FAILED_PRECONDITION, "moved-from RewardStream"};
  return error;
}
}  // namespace

Result<uint64_t> RewardStream::Send(std::vector<v1::Observation> observations) {
  if (!impl_) return MovedFrom();
  return impl_->Send(MakeRequest(impl_->session_id(), std::move(observations)), true);
}

Result<uint64_t> RewardStream::Send(const std::string& session_id,
                                    std::vector<v1::Observation> observations) {
  if (!impl_) return MovedFrom();
  return impl_->Send(MakeRequest(session_id, std::move(observations)), true);
}

Result<uint64_t> RewardStream::Send(const v1::ComputeRewardsRequest& request) {
  if (!impl_) return MovedFrom();
  return impl_->Send(request, false);
}

Result<RewardBatch> RewardStream::Receive() {
  if (!impl_) return MovedFrom();
  return impl_->Receive();
}

Result<RewardBatch> RewardStream::Step(std::vector<v1::Observation> observations) {
  if (!impl_) return MovedFrom();
  return Step(impl_->session_id(), std::move(observations));
}

Result<RewardBatch> RewardStream::Step(const std::string& session_id,
                                       std::vector<v1::Observation> observations) {
  if (!impl_) return MovedFrom();
  if (const size_t waiting = impl_->outstanding(); waiting > 0) {
    return FailedPrecondition("Step with " + std::to_string(waiting) +
                              " answers outstanding: Receive() them first");
  }
  auto sent = impl_->Send(MakeRequest(session_id, std::move(observations)), true);
  if (!sent.ok()) return sent.error();
  return impl_->Receive();
}

Result<void> RewardStream::Close() {
  if (!impl_) return MovedFrom();
  return impl_->Close();
}

size_t RewardStream::outstanding() const { return impl_ ? impl_->outstanding() : 0; }
bool RewardStream::finished() const { return !impl_ || impl_->finished(); }

namespace internal {

RewardStream StartStream(std::shared_ptr<grpc::Channel> channel, v1::RewardService::Stub* stub,
                         const std::string& bearer_token, const std::string& session_id,
                         std::chrono::milliseconds deadline) {
  return RewardStream(std::make_unique<RewardStream::Impl>(std::move(channel), stub, bearer_token,
                                                           session_id, deadline));
}

}  // namespace internal
}  // namespace ar3l::client

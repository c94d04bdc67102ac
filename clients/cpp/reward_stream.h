// RewardStream: one StreamRewards call, for trainers that reward every step of their envs.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "ar3l/v1/reward_service.pb.h"
#include "clients/cpp/result.h"
#include "clients/cpp/types.h"

namespace ar3l::client {

// A bidirectional reward stream, opened by RewardClient::OpenStream. Each request gets
// exactly one response, in request order. Use it as
//   Result<RewardBatch> batch = stream.Step(observations);     // write one, read its answer
// or pipeline with Send() ... Receive() (answers come back in Send order).
//
// Errors: a bad observation is an item error and a bad request (unknown session, too many
// observations) is RewardBatch::error; neither ends the stream. A Result error from Send,
// Receive or Step means the stream itself is over (its final gRPC status, e.g. UNAUTHENTICATED
// or UNAVAILABLE) or the call was misused (FAILED_PRECONDITION, nothing sent).
//
// Threads: one thread at a time, except that one thread may Send while another Receives.
// Movable; the destructor closes the stream (see Close()).
class RewardStream {
 public:
  class Impl;

  explicit RewardStream(std::unique_ptr<Impl> impl);
  RewardStream(RewardStream&&) noexcept;
  RewardStream& operator=(RewardStream&&) noexcept;  // closes the stream it replaces
  ~RewardStream();

  // Writes one request (observations of the stream's session, or of `session_id`) and returns
  // the request id it carries: 0, 1, 2, ... in the order of these calls.
  Result<uint64_t> Send(std::vector<v1::Observation> observations);
  Result<uint64_t> Send(const std::string& session_id, std::vector<v1::Observation> observations);
  // Writes `request` as it is (its own request_id, any session).
  Result<uint64_t> Send(const v1::ComputeRewardsRequest& request);

  // Reads the answer to the oldest request not yet received. FAILED_PRECONDITION when nothing
  // is outstanding.
  Result<RewardBatch> Receive();

  // Send + Receive of one request. FAILED_PRECONDITION (nothing sent) while answers to earlier
  // Send()s are still outstanding.
  Result<RewardBatch> Step(std::vector<v1::Observation> observations);
  Result<RewardBatch> Step(const std::string& session_id,
                           std::vector<v1::Observation> observations);

  // Half-closes, reads (and drops) answers still outstanding, and returns the stream's final
  // status: OK after a clean end. Idempotent; Send and Step fail afterwards.
  Result<void> Close();

  // Requests sent whose answers have not been received.
  size_t outstanding() const;
  // true once the stream has ended (closed by Close() or by the server).
  bool finished() const;

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace ar3l::client

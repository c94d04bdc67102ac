// The reward calls of the service: ComputeRewards (one request), StreamRewards (requests
// decoded while earlier ones are in inference, answered in order) and RelabelRewards (one
// relabeler per call). Checks, converts, submits to the session and answers; the handlers in
// reward_service.cc wrap them with authentication, metrics and shutdown.
#pragma once

#include <grpcpp/grpcpp.h>

#include <cstdint>

#include "ar3l/v1/reward_service.grpc.pb.h"
#include "common/status.h"
#include "services/reward/engine/session_manager.h"
#include "services/reward/server/call_tracker.h"
#include "services/reward/server/service_metrics.h"

namespace ar3l::reward::server {

// Streams whose messages are read as bytes and parsed here: a typed Read() returns false both
// when the client half-closes and when a message does not parse, and taking the second for
// the first ended the call OK with the requests after that message never answered.
using RawRewardStream = grpc::ServerReaderWriter<v1::ComputeRewardsResponse, grpc::ByteBuffer>;
using RawRelabelStream = grpc::ServerReaderWriter<v1::RelabelRewardsResponse, grpc::ByteBuffer>;

class RewardStreams {
 public:
  struct Limits {
    uint32_t max_observations = 4096;          // per request or stream message
    uint64_t max_relabel_frames = 1ull << 24;  // observations per RelabelRewards call
  };
  // Every pointer must outlive this.
  RewardStreams(SessionManager* manager, CallTracker* calls, ServiceMetrics* metrics,
                Limits limits);

  // ComputeRewards: a refused request is the call's status.
  Status Compute(const v1::ComputeRewardsRequest& request, v1::ComputeRewardsResponse* response);
  // StreamRewards: answers every request of `stream` in order. A message that does not parse
  // ends the call INVALID_ARGUMENT, once the requests before it are answered.
  Status AnswerStream(RawRewardStream* stream);
  // RelabelRewards: answers every request of `stream` in order with one relabeler; a
  // whole-call problem ends the call with its status.
  Status AnswerRelabel(RawRelabelStream* stream);

 private:
  struct ComputeCall;
  // One request between its two halves: checked, converted and submitted to its session
  // (StartCompute; whole-request problems come back as a Status, and then nothing is
  // submitted), then collected and answered (FinishCompute).
  Status StartCompute(ComputeCall* call);
  void FinishCompute(ComputeCall* call, v1::ComputeRewardsResponse* response);

  SessionManager* const manager_;
  CallTracker* const calls_;
  ServiceMetrics* const metrics_;
  const Limits limits_;
};

}  // namespace ar3l::reward::server

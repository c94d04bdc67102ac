// gRPC front end of the reward engine: each handler checks its request, converts it
// (convert.h), calls the engine (SessionManager, Session) and maps the status. It holds no
// state of its own: the calls in progress for shutdown are in call_tracker.h, the metrics in
// service_metrics.h, the reward calls' streaming in reward_streams.h.
#pragma once

#include <grpcpp/grpcpp.h>

#include <chrono>
#include <cstdint>
#include <string>

#include "ar3l/v1/reward_service.grpc.pb.h"
#include "common/metrics.h"
#include "services/reward/engine/session_manager.h"
#include "services/reward/server/call_tracker.h"
#include "services/reward/server/reward_streams.h"
#include "services/reward/server/service_metrics.h"

namespace ar3l::reward::server {

struct ServiceOptions {
  std::string auth_token;                    // empty: no authentication
  uint32_t max_observations = 4096;          // per ComputeRewards request or stream message
  uint32_t max_labels = 1000;                // per IngestLabels / FailQueries call
  uint64_t max_relabel_frames = 1ull << 24;  // observations per RelabelRewards call
  std::string server_version = "0.1.0";
  // A session config's empty inference_precision means this.
  InferencePrecision default_precision = InferencePrecision::kFp32;
};

class RewardServiceImpl final : public v1::RewardService::Service {
 public:
  // `metrics` may be null (no metrics); both pointers must outlive the service.
  RewardServiceImpl(SessionManager* manager, MetricsRegistry* metrics, ServiceOptions options);

  grpc::Status CreateSession(grpc::ServerContext*, const v1::CreateSessionRequest*,
                             v1::Session*) override;
  grpc::Status GetSession(grpc::ServerContext*, const v1::GetSessionRequest*,
                          v1::Session*) override;
  grpc::Status ListSessions(grpc::ServerContext*, const v1::ListSessionsRequest*,
                            v1::ListSessionsResponse*) override;
  grpc::Status DeleteSession(grpc::ServerContext*, const v1::DeleteSessionRequest*,
                             v1::DeleteSessionResponse*) override;
  grpc::Status ComputeRewards(grpc::ServerContext*, const v1::ComputeRewardsRequest*,
                              v1::ComputeRewardsResponse*) override;
  // StreamRewards and RelabelRewards read their messages as bytes and parse them themselves
  // (see RawRewardStream; the constructor installs these handlers in place of the generated
  // ones).
  grpc::Status StreamRewardsRaw(grpc::ServerContext* context, RawRewardStream* stream);
  grpc::Status RelabelRewardsRaw(grpc::ServerContext* context, RawRelabelStream* stream);
  grpc::Status LeaseQueries(grpc::ServerContext*, const v1::LeaseQueriesRequest*,
                            v1::LeaseQueriesResponse*) override;
  grpc::Status IngestLabels(grpc::ServerContext*, const v1::IngestLabelsRequest*,
                            v1::IngestLabelsResponse*) override;
  grpc::Status FailQueries(grpc::ServerContext*, const v1::FailQueriesRequest*,
                           v1::FailQueriesResponse*) override;
  grpc::Status GetModelInfo(grpc::ServerContext*, const v1::GetModelInfoRequest*,
                            v1::ModelInfo*) override;
  grpc::Status Train(grpc::ServerContext*, const v1::TrainRequest*, v1::ModelInfo*) override;
  grpc::Status ExportCheckpoint(grpc::ServerContext*, const v1::ExportCheckpointRequest*,
                                v1::Checkpoint*) override;
  grpc::Status ImportCheckpoint(grpc::ServerContext*, const v1::Checkpoint*,
                                v1::ModelInfo*) override;
  grpc::Status GetStats(grpc::ServerContext*, const v1::GetStatsRequest*, v1::Stats*) override;

  // Graceful shutdown, first step: from now on new calls (streams too) and new stream messages
  // are answered UNAVAILABLE ("server is shutting down"; clients retry elsewhere) and long
  // polls return at once.
  void BeginDrain() { calls_.BeginDrain(); }
  // Waits until no call or stream message is being worked on, or `deadline`. True when idle.
  bool WaitUntilIdle(std::chrono::system_clock::time_point deadline) {
    return calls_.WaitUntilIdle(deadline);
  }
  // Then ends the open streams (idle: waiting for a message) and, when `grace_expired`, the
  // calls still being worked on UNAVAILABLE "server is shutting down", as the API promises.
  // Left to grpc::Server::Shutdown they would end with gRPC's own message.
  void EndOpenCalls(bool grace_expired) { calls_.EndOpenCalls(grace_expired); }
  // Then waits until no call has been refused for `quiet`, or `deadline`: gRPC itself cancels
  // (CANCELLED) a call that reaches it once grpc::Server::Shutdown has begun, so the server
  // shuts down when the callers still arriving have had their UNAVAILABLE.
  void WaitUntilQuiet(std::chrono::milliseconds quiet,
                      std::chrono::system_clock::time_point deadline) {
    calls_.WaitUntilQuiet(quiet, deadline);
  }
  // Graceful shutdown, when the grace period ends: work that can stop early stops now, keeping
  // what it did (a Train, between two updates: it publishes and checkpoints the updates run
  // and answers UNAVAILABLE "server shutting down: Train stopped after N of M updates ...").
  void StopWork() { calls_.StopWork(); }
  // After StopWork: waits until no call that stops early (Train) is open, or `deadline`;
  // whether none is. EndOpenCalls leaves those calls to answer for themselves.
  bool WaitForStoppingCalls(std::chrono::system_clock::time_point deadline) {
    return calls_.WaitForStoppingCalls(deadline);
  }

 private:
  // Runs one handler body with authentication, metrics and exception safety around it. The
  // call counts as work in progress for WaitUntilIdle and is refused while draining, unless
  // `counts_work_per_message` (a stream: its messages count and are refused one by one).
  template <typename Body>
  grpc::Status Serve(const char* rpc, grpc::ServerContext* context, Body body,
                     bool counts_work_per_message = false);
  // StreamRewardsRaw and RelabelRewardsRaw in place of the generated handlers.
  void InstallRawStreamHandlers();
  // A session or its model as the API reports them, with what storage holds about it.
  void FillSession(const Session& session, v1::Session* out) const;
  void FillModelInfo(const Session& session, v1::ModelInfo* out) const;

  SessionManager* const manager_;
  const ServiceOptions options_;
  const int64_t start_unix_ms_;
  CallTracker calls_;
  ServiceMetrics metrics_;
  RewardStreams streams_;
};

}  // namespace ar3l::reward::server

// gRPC front end of the reward engine: validates, translates, maps errors. Holds no state of
// its own beyond metrics; everything else lives in the SessionManager.
#pragma once

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <list>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "ar3l/v1/reward_service.grpc.pb.h"
#include "common/metrics.h"
#include "services/reward/engine/session_manager.h"
#include "services/reward/server/convert.h"

namespace ar3l::reward::server {

struct ServiceOptions {
  std::string auth_token;                    // empty: no authentication
  uint32_t max_observations = 4096;          // per ComputeRewards request or stream message
  uint32_t max_labels = 1000;                // per IngestLabels / FailQueries call
  uint64_t max_relabel_frames = 1ull << 24;  // observations per RelabelRewards call
  std::string server_version = "0.1.0";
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
  // StreamRewards reads its messages as bytes and parses them itself (the constructor installs
  // this handler in place of the generated one): a typed Read() returns false both when the
  // client half-closes and when a message does not parse, and taking the second for the first
  // ended the call OK with the requests after that message never answered.
  using RawRewardStream = grpc::ServerReaderWriter<v1::ComputeRewardsResponse, grpc::ByteBuffer>;
  grpc::Status StreamRewardsRaw(grpc::ServerContext* context, RawRewardStream* stream);
  // RelabelRewards likewise (the constructor installs this handler): its messages as bytes.
  using RawRelabelStream = grpc::ServerReaderWriter<v1::RelabelRewardsResponse, grpc::ByteBuffer>;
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
  void BeginDrain();
  // Waits until no call or stream message is being worked on, or `deadline`. True when idle.
  bool WaitUntilIdle(std::chrono::system_clock::time_point deadline);
  // Then ends the open streams (idle: waiting for a message) and, when `grace_expired`, the
  // calls still being worked on UNAVAILABLE "server is shutting down", as the API promises.
  // Left to grpc::Server::Shutdown they would end with gRPC's own message.
  void EndOpenCalls(bool grace_expired);
  // Then waits until no call has been refused for `quiet`, or `deadline`: gRPC itself cancels
  // (CANCELLED) a call that reaches it once grpc::Server::Shutdown has begun, so the server
  // shuts down when the callers still arriving have had their UNAVAILABLE.
  void WaitUntilQuiet(std::chrono::milliseconds quiet,
                      std::chrono::system_clock::time_point deadline);
  // Graceful shutdown, when the grace period ends: work that can stop early stops now, keeping
  // what it did (a Train, between two updates: it publishes and checkpoints the updates run
  // and answers UNAVAILABLE "server shutting down: Train stopped after N of M updates ...").
  void StopWork();
  // After StopWork: waits until no call that stops early (Train) is open, or `deadline`;
  // whether none is. EndOpenCalls leaves those calls to answer for themselves.
  bool WaitForStoppingCalls(std::chrono::system_clock::time_point deadline);

 private:
  // Counts one unit of work (a unary call, a stream message) for WaitUntilIdle.
  class WorkScope {
   public:
    explicit WorkScope(RewardServiceImpl* service);
    ~WorkScope();
    WorkScope(const WorkScope&) = delete;
    WorkScope& operator=(const WorkScope&) = delete;

   private:
    RewardServiceImpl* service_;
  };
  // A call whose handler is running, for EndOpenCalls.
  struct OpenCall {
    grpc::ServerContext* context;
    bool stream;
    bool stops_early;    // Train: after StopWork it answers itself, between two updates
    bool ended = false;  // by EndOpenCalls
  };
  // Registers one call as open while its handler runs.
  class CallScope {
   public:
    CallScope(RewardServiceImpl* service, grpc::ServerContext* context, bool stream,
              bool stops_early);
    ~CallScope();
    CallScope(const CallScope&) = delete;
    CallScope& operator=(const CallScope&) = delete;
    // Whether EndOpenCalls has ended the call (its status is then already sent).
    bool ended() const;

   private:
    RewardServiceImpl* service_;
    std::list<OpenCall>::iterator open_;
  };
  bool draining() const { return draining_.load(); }
  // UNAVAILABLE "server is shutting down", noted for WaitUntilQuiet.
  Status Refuse();

  // Runs one handler body with authentication, metrics and exception safety around it. The
  // call counts as work in progress for WaitUntilIdle and is refused while draining, unless
  // `counts_work_per_message` (a stream: its messages count and are refused one by one).
  template <typename Body>
  grpc::Status Serve(const char* rpc, grpc::ServerContext* context, Body body,
                     bool counts_work_per_message = false);
  // One ComputeRewards request between its two halves: checked, converted and submitted to
  // its session (StartCompute), then collected and answered (FinishCompute). Streams start
  // the next request while this one is in inference.
  struct ComputeCall {
    const v1::ComputeRewardsRequest* request = nullptr;  // the engine views its frames
    v1::ComputeRewardsRequest owned_request;             // a stream's message, read here
    std::chrono::steady_clock::time_point start;
    Status status;  // a refusal of the whole request (then nothing was submitted)
    std::shared_ptr<Session> session;
    ObservationViews views;  // what the engine takes, and what was refused before it
    std::unique_ptr<Session::Pending> pending;
    std::optional<WorkScope> work;  // from read to answer: shutdown waits for it
  };
  // The body of StreamRewards: answers every request of `stream` in order. A message that
  // does not parse ends the call INVALID_ARGUMENT, once the requests before it are answered.
  Status AnswerStream(RawRewardStream* stream);
  // The body of RelabelRewards: answers every request of `stream` in order with one
  // relabeler; a whole-call problem ends the call with its status.
  Status AnswerRelabel(RawRelabelStream* stream);
  // Whole-request problems come back as a Status, and then nothing is submitted.
  Status StartCompute(ComputeCall* call);
  void FinishCompute(ComputeCall* call, v1::ComputeRewardsResponse* response);
  Status FillSession(const Session& session, v1::Session* out);
  Status FillModelInfo(const Session& session, v1::ModelInfo* out);
  void RegisterMetrics();

  std::atomic<bool> draining_{false};
  std::atomic<int64_t> last_refusal_{0};  // steady_clock ticks, for WaitUntilQuiet
  mutable std::mutex calls_mutex_;
  std::list<OpenCall> open_calls_;
  std::atomic<bool> work_stopped_{false};
  std::mutex work_mutex_;
  std::condition_variable work_done_;
  int64_t work_in_progress_ = 0;

  SessionManager* const manager_;
  MetricsRegistry* const metrics_;
  const ServiceOptions options_;
  const int64_t start_unix_ms_;
  CounterFamily* requests_ = nullptr;
  HistogramFamily* latency_ = nullptr;
  Counter* frames_ = nullptr;
  Counter* frame_errors_ = nullptr;
  Counter* relabel_frames_ = nullptr;
  CounterFamily* labels_ = nullptr;
};

}  // namespace ar3l::reward::server

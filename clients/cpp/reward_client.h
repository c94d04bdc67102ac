// The thin C++ client of the AR3L reward service (ar3l.v1.RewardService, see
// proto/ar3l/v1/reward_service.proto for what every call does and which errors it returns).
// A trainer links one CMake target:
//   target_link_libraries(my_trainer PRIVATE ar3l_client)
//
//   ar3l::client::ClientOptions options;
//   options.bearer_token = token;  // if the server has one
//   auto client = ar3l::client::RewardClient::Connect("127.0.0.1:50051", options);
//   if (!client.ok()) { ... client.error().ToString() ... }
//   v1::SessionConfig config;
//   config.set_goal("Keep moving clockwise around the ring.");
//   auto session = client->CreateSession("", config);
//   ar3l::client::RewardStream stream = client->OpenStream(session->id());
//   auto batch = stream.Step({ObservationBuilder("0").Step(0).RawRgb8(rgb, 84, 84).Build()});
//
// Every call returns a Result: the value, or an Error with the gRPC status code and message.
// Per-item problems (a bad frame, a rejected label) are per-item results, never a failed call.
// A RewardClient is safe to use from several threads at once.
#pragma once

#include <grpcpp/channel.h>

#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "ar3l/v1/reward_service.grpc.pb.h"
#include "clients/cpp/observation.h"
#include "clients/cpp/result.h"
#include "clients/cpp/reward_stream.h"
#include "clients/cpp/types.h"
#include "grpc/health/v1/health.grpc.pb.h"

namespace ar3l::client {

// TLS of the channel. Server authentication always; mutual TLS when a client certificate and
// key are given.
struct TlsOptions {
  std::string root_ca_pem;      // CA(s) that signed the server's certificate; empty = system roots
  std::string client_cert_pem;  // mutual TLS: the client's certificate chain ...
  std::string client_key_pem;   // ... and its private key (both or neither)
  // Check the server certificate against this name instead of the address's host (e.g. when
  // connecting by IP to a server whose certificate names a host). Empty = the host.
  std::string server_name_override;
};

struct ClientOptions {
  // Sent as `authorization: Bearer <token>` on every call; empty = no token.
  std::string bearer_token;
  // Unset: plaintext (insecure) channel.
  std::optional<TlsOptions> tls;
  // Deadline of every unary call but the long ones below; 0 = none. LeaseQueries adds its
  // max_wait_ms to it.
  std::chrono::milliseconds default_deadline{30000};
  // Deadline of Train, ExportCheckpoint and ImportCheckpoint; 0 = none.
  std::chrono::milliseconds long_call_deadline{600000};
  // Largest message sent or received (the server's default limit is 64 MiB too).
  int max_message_bytes = 64 << 20;
};

using ServingStatus = grpc::health::v1::HealthCheckResponse::ServingStatus;

class RewardClient {
 public:
  // Creates the channel (connecting lazily, on the first call). Fails only for bad options
  // (INVALID_ARGUMENT): an empty address, a token that cannot be sent as metadata, a client
  // certificate without its key, a non-positive max_message_bytes.
  static Result<RewardClient> Connect(const std::string& address, ClientOptions options = {});

  // grpc.health.v1.Health/Check of `service` ("" = the whole server; "ar3l.v1.RewardService").
  Result<ServingStatus> HealthCheck(const std::string& service = "") const;

  // ---- sessions ------------------------------------------------------------------------------
  // `session_id` empty: a random "s-" + 16 hex digits chosen here (the server's form), so the
  // call carries the ar3l-session-id metadata a session-routing proxy needs (docs/scaling.md).
  Result<v1::Session> CreateSession(const std::string& session_id,
                                    const v1::SessionConfig& config) const;
  Result<v1::Session> GetSession(const std::string& session_id) const;
  // One page; page_size 0 = the server's default (100).
  Result<v1::ListSessionsResponse> ListSessions(uint32_t page_size = 0,
                                                const std::string& page_token = "") const;
  // Every page, concatenated.
  Result<std::vector<v1::Session>> ListAllSessions() const;
  Result<void> DeleteSession(const std::string& session_id) const;

  // ---- rewards -------------------------------------------------------------------------------
  // One item per observation, in order; whole-request problems (unknown session, more than
  // 4096 observations) are the Result's error.
  Result<RewardBatch> ComputeRewards(const std::string& session_id,
                                     std::vector<v1::Observation> observations,
                                     uint64_t request_id = 0) const;
  Result<RewardBatch> ComputeRewards(const v1::ComputeRewardsRequest& request) const;

  // Rewards frames again with the session's newest model, in one RelabelRewards call (one
  // model version for all; see the proto for the rules): `observations` are sent in messages
  // of at most `per_message` (<= 4096; keep messages under the message-size limit: 1024 raw
  // 84 x 84 frames are 21 MiB) while the answers come back. Fails with FAILED_PRECONDITION
  // when the newest version is below `min_model_version`.
  Result<RelabelResult> Relabel(const std::string& session_id,
                                const std::vector<v1::Observation>& observations,
                                std::optional<uint64_t> min_model_version = std::nullopt,
                                size_t per_message = 1024) const;
  // Opens a StreamRewards call; `session_id` is the session of Send(observations) and
  // Step(observations) (and routing metadata), "" = name it per request. `deadline` bounds the
  // whole stream; 0 = none.
  RewardStream OpenStream(const std::string& session_id = "",
                          std::chrono::milliseconds deadline = std::chrono::milliseconds(0)) const;

  // ---- labelling -----------------------------------------------------------------------------
  // Leases up to `max_queries` pending queries of `session_id` ("" = of any session), with both
  // images and the ground truths the trainer sent. `lease_ms` 0 = 5 minutes; `max_wait_ms` >
  // 0 long-polls that long when nothing is pending. An empty vector is not an error.
  Result<std::vector<LeasedQuery>> LeaseQueries(const std::string& session_id, uint32_t max_queries,
                                                uint32_t lease_ms = 0,
                                                const std::string& labeler_id = "",
                                                uint32_t max_wait_ms = 0) const;
  // One outcome per label, in order (accepted, duplicate, or rejected with the reason).
  Result<std::vector<LabelOutcome>> IngestLabels(const std::vector<QueryLabel>& labels) const;
  Result<std::vector<LabelOutcome>> IngestLabels(const std::vector<PairLabel>& labels) const;
  // `routing_session_id`: the ar3l-session-id the call carries ("" = the inline pairs' common
  // session, if any).
  Result<std::vector<LabelOutcome>> IngestLabels(const v1::IngestLabelsRequest& request,
                                                 const std::string& routing_session_id = "") const;
  // Gives leased queries back unlabelled; one outcome per query, in order.
  // `release`: given back untried (e.g. shutting down): no attempt is counted.
  Result<std::vector<FailOutcome>> FailQueries(const std::vector<QueryFailure>& failures,
                                               const std::string& labeler_id = "",
                                               bool release = false) const;

  // ---- models and statistics -----------------------------------------------------------------
  Result<v1::ModelInfo> GetModelInfo(const std::string& session_id) const;
  Result<v1::ModelInfo> Train(const std::string& session_id, uint32_t updates) const;
  // `version` unset: the current model snapshot.
  Result<v1::Checkpoint> ExportCheckpoint(const std::string& session_id,
                                          std::optional<uint64_t> version = std::nullopt) const;
  // Replaces the models of `checkpoint.session_id()` (only `data` is read besides it).
  Result<v1::ModelInfo> ImportCheckpoint(const v1::Checkpoint& checkpoint) const;
  // `session_id` "" = the whole server.
  Result<v1::Stats> GetStats(const std::string& session_id = "") const;

  // The underlying channel and stub, for anything not wrapped here.
  const std::shared_ptr<grpc::Channel>& channel() const { return channel_; }
  v1::RewardService::Stub* stub() const { return stub_.get(); }

 private:
  RewardClient(std::shared_ptr<grpc::Channel> channel, ClientOptions options);

  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::RewardService::Stub> stub_;
  std::unique_ptr<grpc::health::v1::Health::Stub> health_;
  ClientOptions options_;
};

}  // namespace ar3l::client

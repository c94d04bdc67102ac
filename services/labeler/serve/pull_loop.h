// The labeler's side of the reward service: lease pending queries from one or more reward
// servers, label them with up to N in flight, and send the labels back (IngestLabels), or give
// the query back (FailQueries) when no label came out. A labeler that dies loses nothing: its
// leases expire and the queries return to pending on the server.
#pragma once

#include <atomic>
#include <cstdint>
#include <deque>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "clients/cpp/reward_client.h"
#include "common/mutex.h"
#include "services/labeler/core/labeler.h"

namespace ar3l::labeler {

struct PullOptions {
  std::vector<std::string> reward_servers;  // gRPC addresses
  client::ClientOptions client;             // token, TLS, deadlines for those servers
  std::string session_id;                   // lease only this session's queries; "" = any
  std::string backend;                      // which backend labels them; "" = the first
  int in_flight = 8;                        // pairs being labelled at once, over all servers
  uint32_t lease_ms = 300'000;   // longer than the worst case per query, retries included
  uint32_t max_wait_ms = 2'000;  // long-poll of an empty LeaseQueries
  std::string labeler_id;        // recorded by the servers with the lease
};

class PullLoop {
 public:
  // Connects lazily; INVALID_ARGUMENT for bad options or an unusable address.
  static StatusOr<std::unique_ptr<PullLoop>> Create(Labeler* labeler, PullOptions options);
  ~PullLoop();  // Stop()

  void Start();
  // Stops leasing, cancels the pairs in flight and gives their queries back so that another
  // labeler can take them at once. Idempotent.
  void Stop();

  // Why leasing stopped on its own (budget exhausted, backend paused); empty while running.
  std::string stop_reason() const;

 private:
  struct Server {
    std::string address;
    std::unique_ptr<client::RewardClient> client;
  };
  struct Work {
    Server* server;
    client::LeasedQuery query;
  };

  PullLoop(Labeler* labeler, PullOptions options, std::vector<Server> servers);
  void LeaseLoop(Server* server);
  void WorkerLoop();
  void Handle(Work& work);
  // `release`: untried (shutting down): the server counts no attempt.
  void GiveBack(Server* server, const std::vector<client::QueryFailure>& failures,
                bool release = false);
  // A budget or paused-backend condition ends leasing for good.
  bool CheckStopCondition();

  Labeler* const labeler_;
  const PullOptions options_;
  std::vector<Server> servers_;
  std::atomic<bool> stopping_{false};
  std::atomic<bool> started_{false};
  mutable Mutex mutex_;
  CondVar changed_;
  std::deque<Work> queue_ AR3L_GUARDED_BY(mutex_);
  int busy_ AR3L_GUARDED_BY(mutex_) = 0;  // workers labelling right now
  std::string stop_reason_ AR3L_GUARDED_BY(mutex_);
  std::vector<std::thread> threads_;
};

}  // namespace ar3l::labeler

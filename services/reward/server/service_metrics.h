// The reward service's Prometheus metrics: what the handlers count (RPCs, latency, frames,
// labels) and the families read from the sessions when scraped (queries by status, model
// versions, training loss and accuracy, dropped updates, labels used).
#pragma once

#include <chrono>
#include <string>

#include "common/metrics.h"
#include "services/reward/engine/session_manager.h"

namespace ar3l::reward::server {

class ServiceMetrics {
 public:
  // Registers every family in `registry` (null: counts nothing); the scraped families read
  // `manager`. Both must outlive this.
  ServiceMetrics(MetricsRegistry* registry, SessionManager* manager);

  // One RPC ended with `code` ("OK", ...), `start` at its start.
  void CountCall(const char* rpc, const char* code, std::chrono::steady_clock::time_point start);
  // One stream message answered ("StreamRewards.message"), `start` when it was read.
  void ObserveLatency(const char* what, std::chrono::steady_clock::time_point start);
  // Observations of a ComputeRewards / StreamRewards request: rewarded and rejected.
  void CountFrames(uint64_t rewarded, uint64_t rejected);
  void CountRelabelFrames(uint64_t rewarded);
  // One IngestLabels item by outcome ("ACCEPTED", "DUPLICATE", "REJECTED").
  void CountLabel(const std::string& outcome);

 private:
  void RegisterSessionFamilies(MetricsRegistry* registry, SessionManager* manager);

  CounterFamily* requests_ = nullptr;
  HistogramFamily* latency_ = nullptr;
  Counter* frames_ = nullptr;
  Counter* frame_errors_ = nullptr;
  Counter* relabel_frames_ = nullptr;
  CounterFamily* labels_ = nullptr;
};

}  // namespace ar3l::reward::server

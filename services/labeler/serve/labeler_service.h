// gRPC front end of the labeler core: LabelerService (LabelPair, GetLabelerStats), thin
// handlers that validate, translate and map Status to gRPC codes; plus the Prometheus metrics
// read from the core's counters.
#pragma once

#include <string>

#include "ar3l/v1/labeler_service.grpc.pb.h"
#include "common/metrics.h"
#include "services/labeler/core/labeler.h"

namespace ar3l::labeler {

class LabelerServiceImpl final : public v1::LabelerService::Service {
 public:
  // `labeler` and `metrics` must outlive the service. `auth_token` empty = no token.
  LabelerServiceImpl(Labeler* labeler, MetricsRegistry* metrics, std::string auth_token);

  grpc::Status LabelPair(grpc::ServerContext* context, const v1::LabelPairRequest* request,
                         v1::LabelPairResponse* response) override;
  grpc::Status GetLabelerStats(grpc::ServerContext* context, const v1::GetLabelerStatsRequest*,
                               v1::LabelerStats* response) override;

 private:
  Labeler* const labeler_;
  const std::string auth_token_;
  CounterFamily* requests_ = nullptr;  // by rpc and code
};

// The core's counters as a LabelerStats message.
void StatsToProto(const Labeler& labeler, v1::LabelerStats* out);

// Exposes the core's counters as Prometheus families (ar3l_labeler_*).
void RegisterLabelerMetrics(const Labeler* labeler, MetricsRegistry* metrics);

}  // namespace ar3l::labeler

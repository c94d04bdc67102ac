// Translation between the wire types (ar3l.v1) and the engine's, plus status mapping. The
// only place that knows both; handlers stay thin.
#pragma once

#include <grpcpp/support/status.h>

#include <optional>
#include <string>
#include <vector>

#include "ar3l/v1/reward_service.pb.h"
#include "common/image.h"
#include "common/status.h"
#include "services/reward/engine/pass_scoring.h"
#include "services/reward/engine/session_settings.h"
#include "services/reward/reward_models.h"
#include "storage/labels.h"
#include "storage/types.h"

namespace ar3l::reward::server {

// Unset fields take the defaults documented in the proto; errors name the field.
StatusOr<SessionSettings> SettingsFromProto(const v1::SessionConfig& config);
v1::SessionConfig SettingsToProto(const SessionSettings& settings);

StatusOr<storage::Frame> FrameFromProto(const v1::Image& image, const std::string& where);
void FrameToProto(const storage::StoredFrame& stored, v1::Image* out);

void RewardToProto(const RewardValues& values, v1::Reward* out);

void MetricsToProto(const TrainingMetrics& metrics, v1::TrainingMetrics* out);

// The observations of a request as the engine takes them: `usable` (with their request
// positions) and, per request item, the problem that kept it from the engine (non-finite
// numbers, an unusable encoding), which keeps its place in the response.
struct ObservationViews {
  std::vector<ObservationView> usable;
  std::vector<size_t> position;
  std::vector<std::optional<Status>> invalid;
};
// ComputeRewards, StreamRewards and RelabelRewards: the views point into `observations`.
ObservationViews ViewObservations(
    const google::protobuf::RepeatedPtrField<v1::Observation>& observations);

// One IngestLabels item; errors are prefixed with `where` ("labels[3]").
StatusOr<storage::LabelSubmission> SubmissionFromProto(const v1::LabelRecord& record,
                                                       const std::string& where);

}  // namespace ar3l::reward::server

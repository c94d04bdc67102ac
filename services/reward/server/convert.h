// Translation between the wire types (ar3l.v1) and the engine's, plus status mapping. The
// only place that knows both; handlers stay thin.
#pragma once

#include <grpcpp/support/status.h>

#include <string>

#include "ar3l/v1/reward_service.pb.h"
#include "services/common/image.h"
#include "services/common/status.h"
#include "services/reward/engine/pass_scoring.h"
#include "services/reward/engine/session_settings.h"
#include "services/reward/reward_models.h"
#include "storage/types.h"

namespace ar3l::reward::server {

// Unset fields take the defaults documented in the proto; errors name the field.
StatusOr<SessionSettings> SettingsFromProto(const v1::SessionConfig& config);
v1::SessionConfig SettingsToProto(const SessionSettings& settings);

StatusOr<storage::Frame> FrameFromProto(const v1::Image& image, const std::string& where);
void FrameToProto(const storage::StoredFrame& stored, v1::Image* out);

void RewardToProto(const RewardValues& values, v1::Reward* out);

void MetricsToProto(const TrainingMetrics& metrics, v1::TrainingMetrics* out);

}  // namespace ar3l::reward::server

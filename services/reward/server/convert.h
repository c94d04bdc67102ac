// Translation between the wire types (ar3l.v1) and the engine's and storage's. The only place
// that knows both; handlers stay thin.
#pragma once

#include <grpcpp/support/status.h>

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "ar3l/v1/reward_service.pb.h"
#include "common/image.h"
#include "common/status.h"
#include "services/reward/engine/pass_scoring.h"
#include "services/reward/engine/session.h"
#include "services/reward/engine/session_settings.h"
#include "services/reward/reward_models.h"
#include "storage/labels.h"
#include "storage/types.h"

namespace ar3l::reward::server {

// Checks of request fields shared by several calls: "session_id: must not be empty";
// LeaseQueries' and FailQueries' labeler_id, at most 256 bytes as every id.
Status RequireSessionId(const std::string& id);
Status CheckLabelerId(const std::string& labeler_id);

// SessionConfig.query_strategy (an int, as an unknown enum value arrives); `field` names it.
StatusOr<QueryStrategy> QueryStrategyFromProto(int value, const std::string& field);
v1::QueryStrategy QueryStrategyToProto(QueryStrategy strategy);

// Unset fields take the defaults documented in the proto (an empty inference_precision: the
// server's `default_precision`); errors name the field.
StatusOr<SessionSettings> SettingsFromProto(
    const v1::SessionConfig& config,
    InferencePrecision default_precision = InferencePrecision::kFp32);
v1::SessionConfig SettingsToProto(const SessionSettings& settings);

StatusOr<storage::Frame> FrameFromProto(const v1::Image& image, const std::string& where);
void FrameToProto(const storage::StoredFrame& stored, v1::Image* out);

void RewardToProto(const RewardValues& values, v1::Reward* out);

void MetricsToProto(const TrainingMetrics& metrics, v1::TrainingMetrics* out);

// `where` ("labels[3]") in front of a reason about the item itself: "labels[3].label: ..."
// when the reason starts with a field path, else "labels[3]: unknown query id 7". Every
// reason about a request's item gets the item's name here, and nowhere else.
std::string ItemReason(const std::string& where, const std::string& reason);

// The observations of a request as the engine takes them: `usable` (with their request
// positions) and, per request item, the problem that kept it from the engine (non-finite
// numbers, an unusable encoding), which keeps its place in the response. Its message names
// the field within the observation ("frame.encoding: ..."), like the engine's errors.
struct ObservationViews {
  std::vector<ObservationView> usable;
  std::vector<size_t> position;
  std::vector<std::optional<Status>> invalid;
};
// ComputeRewards, StreamRewards and RelabelRewards: the views point into `observations`.
ObservationViews ViewObservations(
    const google::protobuf::RepeatedPtrField<v1::Observation>& observations);

// One response item per request item, in order, each error named by its item
// ("observations[3].frame: ..."); returns how many got a reward.
uint64_t ItemsToProto(const ObservationViews& views,
                      const std::vector<StatusOr<RewardValues>>& results,
                      google::protobuf::RepeatedPtrField<v1::ComputeRewardsResponse::Item>* items);

// One IngestLabels item; errors name the field within the record ("label: missing").
StatusOr<storage::LabelSubmission> SubmissionFromProto(const v1::LabelRecord& record);
// The same, errors named by the item, `where` ("labels[3].label: missing").
StatusOr<storage::LabelSubmission> SubmissionFromProto(const v1::LabelRecord& record,
                                                       const std::string& where);
v1::IngestLabelsResponse::Item::Outcome OutcomeToProto(storage::LabelOutcome::Kind kind);

// A leased query as a labeler receives it (LEASED, with both images and the goal).
void QueryToProto(const storage::LeasedQuery& leased, v1::Query* out);
v1::Query::Status QueryStatusToProto(storage::QueryStatus status);

// A session's counters: the engine's and, when they could be read, its stored queries by
// status. `env_steps` and `frames` are one count.
v1::Counters CountersToProto(const SessionCounters& counters,
                             const std::optional<storage::QueryStatusCounts>& queries);
// Adds every field of `from` to `to` (GetStats' sums over sessions).
void AddCounters(const v1::Counters& from, v1::Counters* to);
// Adds a session's replay buffer use and capacity to `replay`.
void AddReplay(const SessionCounters& counters, const SessionSettings& settings,
               v1::ReplayUsage* replay);

}  // namespace ar3l::reward::server

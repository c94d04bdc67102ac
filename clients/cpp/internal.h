// Internals shared by the client's translation units; not part of the public API.
#pragma once

#include <grpcpp/channel.h>
#include <grpcpp/client_context.h>

#include <chrono>
#include <memory>
#include <string>

#include "ar3l/v1/reward_service.grpc.pb.h"
#include "clients/cpp/reward_stream.h"
#include "clients/cpp/types.h"

namespace ar3l::client::internal {

// The metadata key proxies route on.
inline constexpr char kSessionIdKey[] = "ar3l-session-id";

// true when `value` can be sent as an ASCII metadata value (printable 0x20..0x7E).
bool IsLegalMetadataValue(const std::string& value);

// Sets the bearer token, the deadline (0 = none) and, when `session_id` is a legal metadata
// value, the routing key. An illegal session id is left to the server to reject.
void PrepareContext(grpc::ClientContext* context, const std::string& bearer_token,
                    std::chrono::milliseconds deadline, const std::string& session_id);

// The wire answer as plain structs; items that carry neither result become INTERNAL errors.
RewardBatch ToRewardBatch(const v1::ComputeRewardsResponse& response);
RewardItem ToRewardItemAt(const v1::ComputeRewardsResponse::Item& item, int index);

// An error when the server answered a different number of items than it was sent.
std::optional<Error> CheckItemCount(int answered, int sent, const char* what);

// Starts a StreamRewards call.
RewardStream StartStream(std::shared_ptr<grpc::Channel> channel, v1::RewardService::Stub* stub,
                         const std::string& bearer_token, const std::string& session_id,
                         std::chrono::milliseconds deadline);

}  // namespace ar3l::client::internal

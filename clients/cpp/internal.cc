#include "clients/cpp/internal.h"

namespace ar3l::client::internal {

bool IsLegalMetadataValue(const std::string& value) {
  for (char c : value) {
    if (c < 0x20 || c > 0x7e) return false;
  }
  return true;
}

void PrepareContext(grpc::ClientContext* context, const std::string& bearer_token,
                    std::chrono::milliseconds deadline, const std::string& session_id) {
  if (!bearer_token.empty()) context->AddMetadata("authorization", "Bearer " + bearer_token);
  // Ids longer than the API allows (256 bytes) are invalid anyway; keep them out of headers.
  if (!session_id.empty() && session_id.size() <= 256 && IsLegalMetadataValue(session_id)) {
    context->AddMetadata(kSessionIdKey, session_id);
  }
  if (deadline.count() > 0) context->set_deadline(std::chrono::system_clock::now() + deadline);
}

namespace {

RewardItem ToRewardItem(const v1::ComputeRewardsResponse::Item& item, int index) {
  RewardItem out;
  switch (item.result_case()) {
    case v1::ComputeRewardsResponse::Item::kReward:
      out.absolute = item.reward().absolute();
      out.relative = item.reward().relative();
      out.dual = item.reward().dual();
      out.model_version = item.reward().model_version();
      out.absolute_std = item.reward().absolute_std();
      out.relative_p_forward = item.reward().relative_p_forward();
      out.relative_p_backward = item.reward().relative_p_backward();
      out.relative_std_forward = item.reward().relative_std_forward();
      out.relative_std_backward = item.reward().relative_std_backward();
      out.absolute_term = item.reward().absolute_term();
      break;
    case v1::ComputeRewardsResponse::Item::kError:
      out.error = Error::FromCode(item.error().code(), item.error().message());
      break;
    default:
      out.error = Error{grpc::StatusCode::INTERNAL,
                        "items[" + std::to_string(index) + "]: neither a reward nor an error"};
  }
  return out;
}

}  // namespace

RewardItem ToRewardItemAt(const v1::ComputeRewardsResponse::Item& item, int index) {
  return ToRewardItem(item, index);
}

RewardBatch ToRewardBatch(const v1::ComputeRewardsResponse& response) {
  RewardBatch batch;
  batch.request_id = response.request_id();
  if (response.has_error()) {
    batch.error = Error::FromCode(response.error().code(), response.error().message());
  }
  batch.items.reserve(response.items_size());
  for (int i = 0; i < response.items_size(); ++i) {
    batch.items.push_back(ToRewardItem(response.items(i), i));
  }
  return batch;
}

std::optional<Error> CheckItemCount(int answered, int sent, const char* what) {
  if (answered == sent) return std::nullopt;
  return Error{grpc::StatusCode::INTERNAL, "the server answered " + std::to_string(answered) +
                                               " items for " + std::to_string(sent) + " " + what};
}

}  // namespace ar3l::client::internal

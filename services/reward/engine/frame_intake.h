// Frame intake: a request's observations checked and brought to the model input size on the
// caller's thread (DecodeRequest), then converted to the encoders' float layout (EncoderInput,
// on the compute pool). Shared by live inference and relabelling.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "common/image.h"
#include "common/status.h"
#include "services/reward/compute_pool.h"
#include "services/reward/engine/pass_scoring.h"
#include "services/reward/model_config.h"

namespace ar3l::reward {

// One request after intake. `frames[j]` is the frame of request item `positions[j]`; the items
// not in `positions` already hold their error in `results`, the others get their rewards from
// an encoder pass. Not thread-safe: one thread at a time works on it (the caller, then the
// inference thread, then the caller again, handed over by InferenceBatcher).
struct DecodedRequest {
  const std::vector<ObservationView>* request = nullptr;
  std::vector<StatusOr<RewardValues>> results;  // one per request item
  // HWC RGB8 at the model size, one per encodable item: into the request when a raw frame has
  // that size already, else into `decoded`.
  std::vector<const uint8_t*> frames;
  std::vector<uint8_t> decoded;   // [request size, H, W, 3] once any frame needs decoding
  std::vector<size_t> positions;  // request positions of `frames`, in order
};

// The API's ids (Observation.env_id and episode_id, labeler ids) have at most this many bytes
// (common.proto). Storage keeps the same limit: a longer env id rewarded here failed later, when
// its frame was sampled into a query.
inline constexpr size_t kMaxIdBytes = 256;

// Checks and decodes every observation of `request` (which must outlive the result): an empty
// or too long env id, a too long episode id or an undecodable frame becomes that item's error
// ("env_id: ...", "episode_id: ...", "frame: ..."). Decoding runs on this thread.
DecodedRequest DecodeRequest(const std::vector<ObservationView>& request, const ModelConfig& model,
                             const DecodeLimits& limits);

// [count, 3, H, W] floats in [0, 1] of `count` HWC RGB8 frames at the model size, converted on
// `pool` (null: on this thread) at `priority`.
std::vector<float> EncoderInput(const uint8_t* const* frames, size_t count,
                                const ModelConfig& model, ComputePool* pool,
                                ComputePool::Priority priority = ComputePool::Priority::kNormal);

}  // namespace ar3l::reward

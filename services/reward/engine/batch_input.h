// The input side of an encoder pass: a request's frames checked and brought to the model size
// (PrepareBatch, on the caller's thread), then converted to the encoders' float layout
// (EncoderInput, on the compute pool).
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

// One request on its way: decoded on the caller's thread (PrepareBatch), rewarded on the
// session's inference thread together with whatever else is queued, finished on the caller's
// thread again (replay compression, counters).
struct PreparedBatch {
  const std::vector<ObservationView>* batch = nullptr;
  std::vector<StatusOr<RewardValues>> results;
  // HWC RGB8 at the model size, one per valid frame: into the request when a raw frame has
  // that size already, else into `decoded`. The inference thread converts them to floats
  // straight into the merged encoder input, on the compute pool.
  std::vector<const uint8_t*> frames;
  std::vector<uint8_t> decoded;  // [batch size, H, W, 3] once any frame needs decoding
  std::vector<size_t> valid;     // request positions of decodable frames, in order
};

// The API's ids (Observation.env_id and episode_id, labeler ids) have at most this many bytes
// (common.proto). Storage keeps the same limit: a longer env id rewarded here failed later, when
// its frame was sampled into a query.
inline constexpr size_t kMaxIdBytes = 256;

// Checks and decodes every observation of `batch` (which must outlive the result): an empty
// or too long env id, a too long episode id or an undecodable frame becomes that item's error
// ("env_id: ...", "episode_id: ...", "frame: ...").
PreparedBatch PrepareBatch(const std::vector<ObservationView>& batch, const ModelConfig& model,
                           const DecodeLimits& limits);

// [count, 3, H, W] floats in [0, 1] of `count` HWC RGB8 frames at the model size, converted on
// `pool` (null: on this thread) at `priority`.
std::vector<float> EncoderInput(const uint8_t* const* frames, size_t count,
                                const ModelConfig& model, ComputePool* pool,
                                ComputePool::Priority priority = ComputePool::Priority::kNormal);
// The frames of all `batches`, in order.
std::vector<float> EncoderInput(const std::vector<PreparedBatch*>& batches,
                                const ModelConfig& model, ComputePool* pool);

}  // namespace ar3l::reward

#include "services/reward/engine/batch_input.h"

#include <algorithm>
#include <string>
#include <string_view>

namespace ar3l::reward {
namespace {

Status CheckIdLength(const char* field, std::string_view id) {
  if (id.size() <= kMaxIdBytes) return Status::Ok();
  return InvalidArgumentError(std::string(field) + ": " + std::to_string(id.size()) +
                              " bytes; at most " + std::to_string(kMaxIdBytes));
}

}  // namespace

PreparedBatch PrepareBatch(const std::vector<ObservationView>& batch, const ModelConfig& mc,
                           const DecodeLimits& limits) {
  const size_t frame_bytes = 3ull * mc.input_height * mc.input_width;
  PreparedBatch prepared;
  prepared.batch = &batch;
  prepared.results.assign(batch.size(), InternalError("not computed"));
  prepared.frames.reserve(batch.size());
  for (size_t i = 0; i < batch.size(); ++i) {
    const ObservationView& obs = batch[i];
    if (obs.env_id.empty()) {
      prepared.results[i] = InvalidArgumentError("env_id: must not be empty");
      continue;
    }
    if (Status ids = CheckIdLength("env_id", obs.env_id); !ids.ok()) {
      prepared.results[i] = ids;
      continue;
    }
    if (Status ids = CheckIdLength("episode_id", obs.episode_id); !ids.ok()) {
      prepared.results[i] = ids;
      continue;
    }
    uint8_t* scratch = nullptr;
    if (!IsRawAtSize(obs.frame, mc.input_width, mc.input_height)) {
      // Sized once, before any pointer into it is kept.
      if (prepared.decoded.empty()) prepared.decoded.resize(batch.size() * frame_bytes);
      scratch = prepared.decoded.data() + i * frame_bytes;
    }
    StatusOr<const uint8_t*> frame =
        PrepareFrameRgb(obs.frame, limits, mc.input_width, mc.input_height, scratch);
    if (!frame.ok()) {
      prepared.results[i] = Status(frame.status().code(), "frame: " + frame.status().message());
      continue;
    }
    prepared.frames.push_back(*frame);
    prepared.valid.push_back(i);
  }
  return prepared;
}

std::vector<float> EncoderInput(const uint8_t* const* frames, size_t count, const ModelConfig& mc,
                                ComputePool* pool, ComputePool::Priority priority) {
  const size_t floats = 3ull * mc.input_height * mc.input_width;
  std::vector<float> input(count * floats);
  // A few frames per task: the conversion is memory-bound, and every core takes part.
  constexpr size_t kFramesPerTask = 8;
  const int tasks = static_cast<int>((count + kFramesPerTask - 1) / kFramesPerTask);
  auto convert = [&](int task) {
    const size_t end = std::min(count, (task + 1) * kFramesPerTask);
    for (size_t i = task * kFramesPerTask; i < end; ++i) {
      HwcToChwFloat(frames[i], mc.input_width, mc.input_height, input.data() + i * floats);
    }
  };
  if (pool != nullptr && tasks > 1) {
    pool->Start(tasks, convert, priority)->Wait();
  } else {
    for (int task = 0; task < tasks; ++task) convert(task);
  }
  return input;
}

std::vector<float> EncoderInput(const std::vector<PreparedBatch*>& batches, const ModelConfig& mc,
                                ComputePool* pool) {
  std::vector<const uint8_t*> frames;
  for (const PreparedBatch* b : batches) {
    frames.insert(frames.end(), b->frames.begin(), b->frames.end());
  }
  return EncoderInput(frames.data(), frames.size(), mc, pool);
}

}  // namespace ar3l::reward

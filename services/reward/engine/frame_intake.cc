#include "services/reward/engine/frame_intake.h"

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

DecodedRequest DecodeRequest(const std::vector<ObservationView>& request, const ModelConfig& mc,
                             const DecodeLimits& limits) {
  const size_t frame_bytes = 3ull * mc.input_height * mc.input_width;
  DecodedRequest intake;
  intake.request = &request;
  intake.results.assign(request.size(), InternalError("not computed"));
  intake.frames.reserve(request.size());
  for (size_t i = 0; i < request.size(); ++i) {
    const ObservationView& obs = request[i];
    if (obs.env_id.empty()) {
      intake.results[i] = InvalidArgumentError("env_id: must not be empty");
      continue;
    }
    if (Status ids = CheckIdLength("env_id", obs.env_id); !ids.ok()) {
      intake.results[i] = ids;
      continue;
    }
    if (Status ids = CheckIdLength("episode_id", obs.episode_id); !ids.ok()) {
      intake.results[i] = ids;
      continue;
    }
    uint8_t* scratch = nullptr;
    if (!IsRawAtSize(obs.frame, mc.input_width, mc.input_height)) {
      // Sized once, before any pointer into it is kept.
      if (intake.decoded.empty()) intake.decoded.resize(request.size() * frame_bytes);
      scratch = intake.decoded.data() + i * frame_bytes;
    }
    StatusOr<const uint8_t*> frame =
        PrepareFrameRgb(obs.frame, limits, mc.input_width, mc.input_height, scratch);
    if (!frame.ok()) {
      intake.results[i] = Status(frame.status().code(), "frame: " + frame.status().message());
      continue;
    }
    intake.frames.push_back(*frame);
    intake.positions.push_back(i);
  }
  return intake;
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

}  // namespace ar3l::reward

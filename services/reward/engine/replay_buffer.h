// Recent episodes' frames, kept compressed, for drawing VLM query pairs. Bounded by episode
// count and bytes: the oldest whole episodes go first. Not thread-safe (the session locks).
#pragma once

#include <cstdint>
#include <list>
#include <optional>
#include <random>
#include <string>
#include <unordered_map>
#include <vector>

#include "common/image.h"

namespace ar3l::reward {

struct ReplayFrame {
  std::string env_id;
  std::string episode_id;
  uint64_t step = 0;
  ImageEncoding encoding = ImageEncoding::kPng;  // PNG or JPEG bytes (never raw)
  uint32_t width = 0;
  uint32_t height = 0;
  std::string data;
  std::optional<double> ground_truth;
  // The frame as the encoders see it (HWC RGB8 at the model input size), kept only for the
  // active query strategies, which score candidates with it; empty otherwise.
  std::string model_rgb;
};

class ReplayBuffer {
 public:
  // Bookkeeping per frame beyond its bytes, counted against max_bytes.
  static constexpr size_t kFrameOverheadBytes = 128;

  ReplayBuffer(size_t max_episodes, size_t max_bytes);

  // Appends to the frame's (env, episode); evicts the oldest episodes while over capacity
  // (never the episode just written to, so one huge episode still keeps its newest frames).
  void Add(ReplayFrame frame);

  // Uniform over the held (episode, step) positions; nullptr when empty.
  const ReplayFrame* SampleUniform(std::mt19937_64& rng) const;

  size_t frame_count() const { return frame_count_; }
  size_t episode_count() const { return episodes_.size(); }
  size_t bytes() const { return bytes_; }
  size_t max_bytes() const { return max_bytes_; }

 private:
  struct Episode {
    std::string key;
    std::vector<ReplayFrame> frames;
    size_t first_held = 0;  // frames before this were dropped to fit the byte budget
  };

  static size_t Cost(const ReplayFrame& frame) {
    return frame.data.size() + frame.model_rgb.size() + kFrameOverheadBytes;
  }
  void EvictWhileOver(Episode* keep);

  size_t max_episodes_;
  size_t max_bytes_;
  size_t bytes_ = 0;
  size_t frame_count_ = 0;
  std::list<Episode> episodes_;  // oldest first
  std::unordered_map<std::string, std::list<Episode>::iterator> by_key_;
};

// Turns env steps into due events at a rate of `per_1000` per 1000 steps, carrying the
// remainder, so 50 per 1000 means exactly one every 20 steps over any long run.
class StepSchedule {
 public:
  explicit StepSchedule(uint32_t per_1000) : per_1000_(per_1000) {}
  uint64_t AddSteps(uint64_t steps) {
    credit_ += steps * per_1000_;
    const uint64_t due = credit_ / 1000;
    credit_ %= 1000;
    return due;
  }

 private:
  uint64_t per_1000_;
  uint64_t credit_ = 0;
};

}  // namespace ar3l::reward

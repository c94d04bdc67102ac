// RingWorld observations for the client tests: 84x84 frames (the models' input size) of
// random-walking agents, with the position as ground truth.
#pragma once

#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include "ar3l/v1/common.pb.h"

namespace ar3l::testing {

inline constexpr int kFrameSize = 84;
inline constexpr char kRingGoal[] = "Keep moving clockwise around the ring.";

// One RAW_RGB8 observation of the agent at `position`, ground truth = position.
v1::Observation RingObservation(const std::string& env_id, const std::string& episode_id,
                                uint64_t step, int position);
// The frame of `position` as a PNG file.
std::string RingPng(int position);

// `count` envs ("0", "1", ...) whose agents take random steps of -1, 0 or +1 position.
class RingEnvs {
 public:
  RingEnvs(int count, unsigned seed);
  // One observation per env at the current step, then every agent moves.
  std::vector<v1::Observation> Step();
  uint64_t steps() const { return step_; }

 private:
  std::vector<int> positions_;
  uint64_t step_ = 0;
  std::mt19937 rng_;
};

}  // namespace ar3l::testing

// Per-environment memory of past embeddings, so every frame is encoded once per model and
// x_{t-k} is read back instead of re-encoded. Torch-free: embeddings are float vectors.
//
// Rules (method-details + what the paper leaves open):
// * A new episode id for an env, or step 0, starts a new episode: the ring is cleared and
//   that frame becomes the episode's first frame. Its relative reward is 0 (no comparison).
// * Step t compares with x_{t-k}; while t < k, with the episode's first frame.
// * A gap (steps skipped): when x_{t-k} was never seen, the newest held frame at or before
//   t-k is used, else the episode's first frame. An episode joined mid-way (first seen at
//   step s > 0) treats that frame as its first frame.
// * A repeat of the newest step (a client retry) is answered against the same reference and
//   replaces the stored embedding. A step below the newest one is an error: episodes only
//   move forward (start a new episode id instead).
// * The env also keeps the absolute score of its previous frame, for the potential-shaped
//   absolute term: x_prev of step t is the newest frame received before t in this episode
//   (for a repeat, the one before the repeated step); the episode's first frame has none.
#pragma once

#include <cstdint>
#include <list>
#include <optional>
#include <string>
#include <unordered_map>
#include <vector>

#include "common/status.h"

namespace ar3l::reward {

class EnvStreams {
 public:
  // k: the comparison offset; embedding_width: floats per embedding; max_envs: envs kept
  // before the least recently used is forgotten (its next frame then starts afresh).
  EnvStreams(uint32_t k, int embedding_width, size_t max_envs = 4096);

  struct StepContext {
    // The reference embedding; nullopt when there is no comparison (an episode's first frame).
    std::optional<std::vector<float>> reference;
    // The absolute score of x_prev; nullopt at an episode's first frame.
    std::optional<float> previous_absolute;
  };
  // Where step `step` of (env, episode) finds its reference and previous score, and records
  // `embedding` and `absolute` as that step's. INVALID_ARGUMENT when the step goes backwards
  // (then nothing changes).
  StatusOr<StepContext> Advance(const std::string& env_id, const std::string& episode_id,
                                uint64_t step, const float* embedding, float absolute = 0.0f);

  size_t env_count() const { return envs_.size(); }
  uint32_t k() const { return k_; }

 private:
  struct Slot {
    bool used = false;
    uint64_t step = 0;
    std::vector<float> embedding;
  };
  struct Env {
    std::string episode_id;
    uint64_t first_step = 0;
    uint64_t newest_step = 0;
    std::vector<float> first_embedding;
    float newest_absolute = 0;         // score of the frame of newest_step
    float before_newest_absolute = 0;  // score of the frame received before it (if any)
    std::vector<Slot> ring;            // k + 1 slots, slot = step % (k + 1)
    std::list<std::string>::iterator lru;
  };

  Env& Touch(const std::string& env_id);
  void StartEpisode(Env& env, const std::string& episode_id, uint64_t step, const float* e);
  const std::vector<float>& Reference(const Env& env, uint64_t step) const;

  uint32_t k_;
  int width_;
  size_t max_envs_;
  std::unordered_map<std::string, Env> envs_;
  std::list<std::string> lru_order_;  // front = most recently used
};

}  // namespace ar3l::reward

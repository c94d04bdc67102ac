// The recent rewards of each env of a session, with the frames they were computed on, for the
// inspector's reward trace (docs/inspector.md). Off (nothing kept, nothing copied) unless the
// server gives it a step count. Memory is bounded twice: at most `steps_per_env` steps per env,
// and at most `max_bytes` over the session, which bounds the envs traced to
// max_bytes / (steps_per_env * frame bytes) (at least one). A new env beyond that takes the
// place of the env updated least recently only when that one has been idle for idle_before_replace
// (10 s); otherwise the new env is not traced (its steps are counted in untraced_steps). So 64 envs
// stepping together keep the same traced envs rather than evicting one another on every step
// (which allocated a trace per step: the 4 x 16 service figure fell 2.4% with the inspector on).
// Recording copies one model-size frame per step (84 x 84 RGB: 21 KB, ~2 us) under a lock held
// only for that copy.
#pragma once

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "common/mutex.h"
#include "services/reward/engine/pass_scoring.h"

namespace ar3l::reward {

struct RewardTraceLimits {
  size_t steps_per_env = 0;  // 0: off
  size_t max_bytes = size_t{32} << 20;
  // A new env may take the place of a traced env idle this long (see above).
  std::chrono::milliseconds idle_before_replace{10000};
};

class RewardTrace {
 public:
  struct Step {
    uint64_t index = 0;  // per env, from 0, never reused: frames are fetched by it
    std::string episode_id;
    uint64_t step = 0;
    RewardValues rewards;
  };
  struct EnvSummary {
    std::string env_id;
    size_t steps = 0;  // kept now
    uint64_t last_step = 0;
    uint64_t last_index = 0;
  };

  // frame_bytes: one HWC RGB8 frame at the model input size.
  RewardTrace(RewardTraceLimits limits, int frame_width, int frame_height);

  bool enabled() const { return limits_.steps_per_env > 0; }
  // Steps of envs not traced because every traced env was active.
  uint64_t untraced_steps() const;
  size_t max_envs() const { return max_envs_; }

  // Records one rewarded step; `rgb` is its frame at the model size (may be null: no frame).
  void Record(std::string_view env_id, std::string_view episode_id, uint64_t step,
              const RewardValues& rewards, const uint8_t* rgb);

  std::vector<EnvSummary> Envs() const;
  // The env's kept steps, oldest first; nullopt for an env not traced.
  std::optional<std::vector<Step>> Steps(const std::string& env_id) const;
  // The frame of step `index` of the env (HWC RGB8, frame_width x frame_height); nullopt once
  // it left the trace or for an unknown env.
  std::optional<std::vector<uint8_t>> Frame(const std::string& env_id, uint64_t index) const;

  int frame_width() const { return width_; }
  int frame_height() const { return height_; }

 private:
  struct Kept {
    Step step;
    std::vector<uint8_t> rgb;  // empty: no frame
  };
  struct EnvTrace {
    std::deque<Kept> steps;
    uint64_t next_index = 0;
    std::chrono::steady_clock::time_point last_touch;
  };

  const RewardTraceLimits limits_;
  const int width_, height_;
  const size_t frame_bytes_;
  const size_t max_envs_;
  mutable Mutex mu_;
  std::map<std::string, EnvTrace, std::less<>> envs_ AR3L_GUARDED_BY(mu_);
  uint64_t untraced_steps_ AR3L_GUARDED_BY(mu_) = 0;
};

}  // namespace ar3l::reward

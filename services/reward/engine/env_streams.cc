#include "services/reward/engine/env_streams.h"

#include <algorithm>

namespace ar3l::reward {

EnvStreams::EnvStreams(uint32_t k, int embedding_width, size_t max_envs)
    : k_(std::max<uint32_t>(1, k)),
      width_(embedding_width),
      max_envs_(std::max<size_t>(1, max_envs)) {}

EnvStreams::Env& EnvStreams::Touch(const std::string& env_id) {
  auto it = envs_.find(env_id);
  if (it != envs_.end()) {
    lru_order_.splice(lru_order_.begin(), lru_order_, it->second.lru);
    return it->second;
  }
  if (envs_.size() >= max_envs_) {
    envs_.erase(lru_order_.back());
    lru_order_.pop_back();
  }
  lru_order_.push_front(env_id);
  Env& env = envs_[env_id];
  env.lru = lru_order_.begin();
  env.ring.resize(k_ + 1);
  return env;
}

void EnvStreams::StartEpisode(Env& env, const std::string& episode_id, uint64_t step,
                              const float* e) {
  env.episode_id = episode_id;
  env.first_step = env.newest_step = step;
  env.first_embedding.assign(e, e + width_);
  for (Slot& slot : env.ring) slot.used = false;
  Slot& slot = env.ring[step % env.ring.size()];
  slot = {true, step, env.first_embedding};
}

const std::vector<float>& EnvStreams::Reference(const Env& env, uint64_t step) const {
  if (step < env.first_step + k_) return env.first_embedding;
  const uint64_t target = step - k_;
  const Slot* best = nullptr;
  for (const Slot& slot : env.ring) {  // newest held step <= t - k
    if (slot.used && slot.step <= target && (best == nullptr || slot.step > best->step)) {
      best = &slot;
    }
  }
  return best ? best->embedding : env.first_embedding;
}

StatusOr<EnvStreams::StepContext> EnvStreams::Advance(const std::string& env_id,
                                                      const std::string& episode_id, uint64_t step,
                                                      const float* embedding, float absolute) {
  Env& env = Touch(env_id);
  const bool new_episode = step == 0 || env.first_embedding.empty() || env.episode_id != episode_id;
  if (new_episode) {
    StartEpisode(env, episode_id, step, embedding);
    env.newest_absolute = absolute;
    return StepContext{};
  }
  if (step < env.newest_step) {
    return InvalidArgumentError("step " + std::to_string(step) + " of env '" + env_id +
                                "' episode '" + episode_id + "' is before its newest step " +
                                std::to_string(env.newest_step) +
                                " (episodes only move forward; use a new episode id)");
  }
  if (step == env.first_step) {  // a retry of the episode's first frame
    env.first_embedding.assign(embedding, embedding + width_);
    env.ring[step % env.ring.size()] = {true, step, env.first_embedding};
    env.newest_absolute = absolute;
    return StepContext{};
  }
  StepContext context;
  context.reference = Reference(env, step);
  if (step == env.newest_step) {  // a repeat: the same x_prev as the first time
    context.previous_absolute = env.before_newest_absolute;
  } else {
    context.previous_absolute = env.newest_absolute;
    env.before_newest_absolute = env.newest_absolute;
  }
  env.newest_absolute = absolute;
  env.newest_step = step;
  env.ring[step % env.ring.size()] = {true, step,
                                      std::vector<float>(embedding, embedding + width_)};
  return context;
}

}  // namespace ar3l::reward

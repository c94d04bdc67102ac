#include "services/reward/engine/reward_trace.h"

#include <algorithm>
#include <cstring>

namespace ar3l::reward {

RewardTrace::RewardTrace(RewardTraceLimits limits, int frame_width, int frame_height)
    : limits_(limits),
      width_(frame_width),
      height_(frame_height),
      frame_bytes_(3ull * static_cast<size_t>(frame_width) * static_cast<size_t>(frame_height)),
      max_envs_(limits.steps_per_env == 0
                    ? 0
                    : std::max<size_t>(
                          1, limits.max_bytes /
                                 std::max<size_t>(1, limits.steps_per_env * (frame_bytes_ + 64)))) {
}

void RewardTrace::Record(std::string_view env_id, std::string_view episode_id, uint64_t step,
                         const RewardValues& rewards, const uint8_t* rgb) {
  if (!enabled()) return;
  const auto now = std::chrono::steady_clock::now();
  MutexLock lock(&mu_);
  auto it = envs_.find(env_id);
  if (it == envs_.end()) {
    if (envs_.size() >= max_envs_) {
      auto oldest = std::min_element(envs_.begin(), envs_.end(), [](const auto& a, const auto& b) {
        return a.second.last_touch < b.second.last_touch;
      });
      if (now - oldest->second.last_touch < limits_.idle_before_replace) {
        ++untraced_steps_;
        return;
      }
      envs_.erase(oldest);
    }
    it = envs_.emplace(std::string(env_id), EnvTrace{}).first;
  }
  EnvTrace& env = it->second;
  env.last_touch = now;
  Kept kept;
  if (env.steps.size() >= limits_.steps_per_env) {
    kept = std::move(env.steps.front());  // reuses the frame's buffer
    env.steps.pop_front();
  }
  kept.step.index = env.next_index++;
  kept.step.episode_id.assign(episode_id);
  kept.step.step = step;
  kept.step.rewards = rewards;
  if (rgb != nullptr) {
    kept.rgb.resize(frame_bytes_);
    std::memcpy(kept.rgb.data(), rgb, frame_bytes_);
  } else {
    kept.rgb.clear();
  }
  env.steps.push_back(std::move(kept));
}

uint64_t RewardTrace::untraced_steps() const {
  MutexLock lock(&mu_);
  return untraced_steps_;
}

std::vector<RewardTrace::EnvSummary> RewardTrace::Envs() const {
  MutexLock lock(&mu_);
  std::vector<EnvSummary> out;
  out.reserve(envs_.size());
  for (const auto& [id, env] : envs_) {
    EnvSummary summary;
    summary.env_id = id;
    summary.steps = env.steps.size();
    if (!env.steps.empty()) {
      summary.last_step = env.steps.back().step.step;
      summary.last_index = env.steps.back().step.index;
    }
    out.push_back(std::move(summary));
  }
  return out;
}

std::optional<std::vector<RewardTrace::Step>> RewardTrace::Steps(const std::string& env_id) const {
  MutexLock lock(&mu_);
  auto it = envs_.find(env_id);
  if (it == envs_.end()) return std::nullopt;
  std::vector<Step> out;
  out.reserve(it->second.steps.size());
  for (const Kept& kept : it->second.steps) out.push_back(kept.step);
  return out;
}

std::optional<std::vector<uint8_t>> RewardTrace::Frame(const std::string& env_id,
                                                       uint64_t index) const {
  MutexLock lock(&mu_);
  auto it = envs_.find(env_id);
  if (it == envs_.end() || it->second.steps.empty()) return std::nullopt;
  const auto& steps = it->second.steps;
  const uint64_t first = steps.front().step.index;
  if (index < first || index - first >= steps.size()) return std::nullopt;
  const Kept& kept = steps[index - first];
  if (kept.rgb.empty()) return std::nullopt;
  return kept.rgb;
}

}  // namespace ar3l::reward

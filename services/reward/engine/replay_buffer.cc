#include "services/reward/engine/replay_buffer.h"

namespace ar3l::reward {

ReplayBuffer::ReplayBuffer(size_t max_episodes, size_t max_bytes)
    : max_episodes_(std::max<size_t>(1, max_episodes)), max_bytes_(max_bytes) {}

void ReplayBuffer::Add(ReplayFrame frame) {
  std::string key = frame.env_id;
  key.push_back('\0');
  key += frame.episode_id;
  auto found = by_key_.find(key);
  if (found == by_key_.end()) {
    episodes_.push_back({key, {}, 0});
    found = by_key_.emplace(key, std::prev(episodes_.end())).first;
  }
  Episode& episode = *found->second;
  bytes_ += Cost(frame);
  ++frame_count_;
  episode.frames.push_back(std::move(frame));
  EvictWhileOver(&episode);
}

void ReplayBuffer::EvictWhileOver(Episode* keep) {
  auto over = [&] { return bytes_ > max_bytes_ || episodes_.size() > max_episodes_; };
  for (auto it = episodes_.begin(); over() && it != episodes_.end();) {
    if (&*it == keep) {
      ++it;
      continue;
    }
    for (size_t i = it->first_held; i < it->frames.size(); ++i) {
      bytes_ -= Cost(it->frames[i]);
      --frame_count_;
    }
    by_key_.erase(it->key);
    it = episodes_.erase(it);
  }
  // Only the episode being written is left over budget: drop its oldest frames.
  while (bytes_ > max_bytes_ && keep->frames.size() - keep->first_held > 1) {
    ReplayFrame& dropped = keep->frames[keep->first_held++];
    bytes_ -= Cost(dropped);
    --frame_count_;
    dropped = ReplayFrame{};  // release its bytes now
  }
}

const ReplayFrame* ReplayBuffer::SampleUniform(std::mt19937_64& rng) const {
  if (frame_count_ == 0) return nullptr;
  size_t index = std::uniform_int_distribution<size_t>(0, frame_count_ - 1)(rng);
  for (const Episode& episode : episodes_) {
    const size_t held = episode.frames.size() - episode.first_held;
    if (index < held) return &episode.frames[episode.first_held + index];
    index -= held;
  }
  return nullptr;  // unreachable while counts are consistent
}

}  // namespace ar3l::reward

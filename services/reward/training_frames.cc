#include "services/reward/training_frames.h"

#include <algorithm>
#include <cstring>
#include <string>
#include <utility>

namespace ar3l::reward {

TrainingFrames::TrainingFrames(size_t frame_bytes, size_t cache_bytes, Loader loader)
    : frame_bytes_(frame_bytes),
      // One minibatch copies each frame out before the next is fetched, so a single slot is
      // enough to make progress; more only saves loads.
      capacity_frames_(std::max<size_t>(1, cache_bytes / std::max<size_t>(1, frame_bytes))),
      loader_(std::move(loader)) {}

TrainingFrames::Handle TrainingFrames::AddInMemory(const uint8_t* chw) {
  const size_t start = in_memory_.size();
  in_memory_.resize(start + frame_bytes_);
  std::memcpy(in_memory_.data() + start, chw, frame_bytes_);
  return static_cast<Handle>(start / frame_bytes_);
}

const uint8_t* TrainingFrames::Fetch(int64_t frame_id, Status* error) {
  if (auto found = cache_.find(frame_id); found != cache_.end()) {
    ++cache_hits_;
    lru_.splice(lru_.begin(), lru_, found->second.position);
    return cache_pixels_.data() + found->second.slot * frame_bytes_;
  }
  size_t slot;
  if (!free_slots_.empty()) {
    slot = free_slots_.back();
    free_slots_.pop_back();
  } else if (cache_.size() < capacity_frames_) {
    slot = cache_.size();
    cache_pixels_.resize((slot + 1) * frame_bytes_);
  } else {  // evict the least recently used
    const int64_t victim = lru_.back();
    lru_.pop_back();
    slot = cache_.at(victim).slot;
    cache_.erase(victim);
  }
  uint8_t* pixels = cache_pixels_.data() + slot * frame_bytes_;
  ++loads_;
  Status loaded =
      loader_ ? loader_(frame_id, pixels) : FailedPreconditionError("no loader for stored frames");
  if (!loaded.ok()) {
    free_slots_.push_back(slot);
    *error = Status(loaded.code(), "frame " + std::to_string(frame_id) + ": " + loaded.message());
    return nullptr;
  }
  lru_.push_front(frame_id);
  cache_.emplace(frame_id, Entry{slot, lru_.begin()});
  return pixels;
}

Status TrainingFrames::Gather(const std::vector<Handle>& handles, uint8_t* out, Handle* failed) {
  for (size_t i = 0; i < handles.size(); ++i) {
    const Handle handle = handles[i];
    const uint8_t* pixels;
    if (handle >= 0) {
      pixels = in_memory_.data() + static_cast<size_t>(handle) * frame_bytes_;
    } else {
      Status error;
      pixels = Fetch(-handle, &error);
      if (pixels == nullptr) {
        if (failed != nullptr) *failed = handle;
        return error;
      }
    }
    std::memcpy(out + i * frame_bytes_, pixels, frame_bytes_);
  }
  return Status::Ok();
}

}  // namespace ar3l::reward

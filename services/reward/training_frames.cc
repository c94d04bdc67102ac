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

void ShiftImage(const uint8_t* image, int channels, int height, int width, int dx, int dy,
                uint8_t* out) {
  for (int c = 0; c < channels; ++c) {
    const uint8_t* plane = image + size_t(c) * height * width;
    uint8_t* out_plane = out + size_t(c) * height * width;
    for (int y = 0; y < height; ++y) {
      const uint8_t* row = plane + size_t(std::clamp(y - dy, 0, height - 1)) * width;
      uint8_t* out_row = out_plane + size_t(y) * width;
      for (int x = 0; x < width; ++x) out_row[x] = row[std::clamp(x - dx, 0, width - 1)];
    }
  }
}

void AugmentPairBatch(const PairAugmentation& augmentation, int channels, int height, int width,
                      std::mt19937_64& rng, std::vector<uint8_t>* pixels,
                      std::vector<int64_t>* labels) {
  if (!augmentation.active()) return;
  const size_t frame = size_t(channels) * height * width;
  const size_t b = labels->size();
  std::vector<uint8_t> first(pixels->begin(), pixels->begin() + b * frame);
  std::vector<uint8_t> second(pixels->begin() + b * frame, pixels->begin() + 2 * b * frame);
  std::vector<int64_t> out_labels = *labels;
  std::vector<uint8_t> scratch(frame);
  // Equal pairs first, from the batch as drawn: an image and a slightly shifted copy.
  const size_t equal = b == 0 ? 0 : size_t(std::lround(augmentation.equal_fraction * b));
  if (equal > 0) {
    const int s = std::max(0, augmentation.equal_shift_pixels);
    std::uniform_int_distribution<size_t> pick(0, 2 * b - 1);
    std::uniform_int_distribution<int> offset(-s, s);
    for (size_t i = 0; i < equal; ++i) {
      const size_t source = pick(rng);
      const uint8_t* image = (source < b ? first.data() : second.data()) + (source % b) * frame;
      ShiftImage(image, channels, height, width, offset(rng), offset(rng), scratch.data());
      first.insert(first.end(), image, image + frame);
      second.insert(second.end(), scratch.begin(), scratch.end());
      out_labels.push_back(-1);
    }
  }
  const size_t total = out_labels.size();
  if (augmentation.swap_orders) {
    std::bernoulli_distribution coin(0.5);
    for (size_t i = 0; i < total; ++i) {
      if (!coin(rng)) continue;
      std::swap_ranges(first.begin() + i * frame, first.begin() + (i + 1) * frame,
                       second.begin() + i * frame);
      if (out_labels[i] >= 0) out_labels[i] = 1 - out_labels[i];
    }
  }
  if (augmentation.shift_pixels > 0) {
    std::uniform_int_distribution<int> offset(-augmentation.shift_pixels,
                                              augmentation.shift_pixels);
    for (std::vector<uint8_t>* images : {&first, &second}) {
      for (size_t i = 0; i < total; ++i) {
        uint8_t* image = images->data() + i * frame;
        ShiftImage(image, channels, height, width, offset(rng), offset(rng), scratch.data());
        std::copy(scratch.begin(), scratch.end(), image);
      }
    }
  }
  pixels->assign(first.begin(), first.end());
  pixels->insert(pixels->end(), second.begin(), second.end());
  *labels = std::move(out_labels);
}

}  // namespace ar3l::reward

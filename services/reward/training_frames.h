// Where a trainer's labelled pairs keep their pixels. Frames given as pixels (tests, offline
// tools) stay in memory for the trainer's life. Frames already stored elsewhere (the session's
// database) are kept as ids only, and their pixels are fetched through a Loader when a
// minibatch needs them, into an LRU cache of at most `cache_bytes`. Holding every label's
// frames at the model size cost 42 KB per pair: 20k labels took a restart to 1.2 GB RSS and
// 10.8 s (decoding all 40k frames up front); with ids only the restart reads no frame at all.
// Not thread-safe: the trainer's thread drives it.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <list>
#include <random>
#include <unordered_map>
#include <vector>

#include "common/status.h"

namespace ar3l::reward {

// A model-input float in [0, 1] as the 8 bits training keeps.
inline uint8_t QuantizePixel(float v) {
  return static_cast<uint8_t>(std::lround(std::clamp(v, 0.0f, 1.0f) * 255.0f));
}

class TrainingFrames {
 public:
  // Fills `chw` (frame_bytes() bytes: [3, H, W] uint8 at the model input size) with stored
  // frame `frame_id` (>= 1), or says why it cannot.
  using Loader = std::function<Status(int64_t frame_id, uint8_t* chw)>;
  // >= 0: a frame held in memory; < 0: stored frame -handle.
  using Handle = int64_t;

  // Without a loader only in-memory frames can be added.
  TrainingFrames(size_t frame_bytes, size_t cache_bytes, Loader loader);

  size_t frame_bytes() const { return frame_bytes_; }
  bool has_loader() const { return static_cast<bool>(loader_); }

  // Keeps a copy of `chw` (frame_bytes() bytes); its handle.
  Handle AddInMemory(const uint8_t* chw);
  static Handle Stored(int64_t frame_id) { return -frame_id; }

  // Copies the pixels of handles[i] to out + i * frame_bytes(), fetching stored frames not in
  // the cache. On a loader error stops and returns it, with the frame's handle in *failed.
  Status Gather(const std::vector<Handle>& handles, uint8_t* out, Handle* failed);

  // Stored frames fetched through the loader, and served from the cache, so far.
  uint64_t loads() const { return loads_; }
  uint64_t cache_hits() const { return cache_hits_; }
  size_t cached_frames() const { return cache_.size(); }
  size_t cache_capacity_frames() const { return capacity_frames_; }

 private:
  // The cached pixels of a stored frame (a slot of cache_pixels_), in LRU order.
  const uint8_t* Fetch(int64_t frame_id, Status* error);

  const size_t frame_bytes_;
  const size_t capacity_frames_;
  const Loader loader_;
  std::vector<uint8_t> in_memory_;  // [frames, frame_bytes]

  std::vector<uint8_t> cache_pixels_;  // grows to capacity_frames_ slots, never shrinks
  std::list<int64_t> lru_;             // frame ids, most recently used first
  struct Entry {
    size_t slot;
    std::list<int64_t>::iterator position;
  };
  std::unordered_map<int64_t, Entry> cache_;
  std::vector<size_t> free_slots_;
  uint64_t loads_ = 0;
  uint64_t cache_hits_ = 0;
};

// How the relative model's minibatches are changed before each update (ModelConfig's
// relative_* options; all off by default, which leaves the batch untouched).
struct PairAugmentation {
  // Each pair is presented in a random order, its label flipped when swapped (1 <-> 0, -1
  // stays), so the head sees every comparison both ways.
  bool swap_orders = false;
  // Each image is shifted by up to +-shift_pixels in x and y (edges replicated), both images
  // of a pair independently (DrQ/SURF-style spatial jitter).
  int shift_pixels = 0;
  // round(equal_fraction * b) extra pairs per minibatch of b: an image of the batch against a
  // copy of itself shifted by up to +-equal_shift_pixels, labelled -1 (equal), which the
  // relative loss trains as class 0 in whichever order: "neither is better".
  double equal_fraction = 0;
  int equal_shift_pixels = 2;
  bool active() const { return swap_orders || shift_pixels > 0 || equal_fraction > 0; }
};

// Rewrites one minibatch in place. pixels: [2b, channels, height, width] uint8, the b first
// images then the b second images; labels: [b] in {-1, 0, 1}. After it, b grows by the equal
// pairs and the layout is the same. Deterministic for a given rng state.
void AugmentPairBatch(const PairAugmentation& augmentation, int channels, int height, int width,
                      std::mt19937_64& rng, std::vector<uint8_t>* pixels,
                      std::vector<int64_t>* labels);

// `image` ([channels, height, width] uint8) moved by (dx, dy) pixels into `out`, the edges
// replicated: out(y, x) = image(clamp(y - dy), clamp(x - dx)).
void ShiftImage(const uint8_t* image, int channels, int height, int width, int dx, int dy,
                uint8_t* out);

}  // namespace ar3l::reward

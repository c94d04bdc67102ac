// Limits and shared resources of the reward engine, set once by the server for every session.
#pragma once

#include <cstddef>
#include <cstdint>

#include "common/image.h"
#include "services/reward/compute_pool.h"
#include "services/reward/engine/reward_trace.h"

namespace ar3l::reward {

struct EngineLimits {
  DecodeLimits decode;
  size_t max_envs_per_session = 4096;
  size_t max_train_updates_per_round = 10;  // keeps the worker responsive to stop
  size_t max_inference_batch = 256;         // observations merged into one encoder pass
  uint64_t max_update_backlog = 500;        // scheduled updates not yet run, at most
  // Frames of one relabel encoder pass. Per frame a 256-frame pass costs about what a 64-frame
  // one does (engine bench), and live passes never wait for more than the member tasks of one
  // such pass that are already running (they run at background priority).
  size_t relabel_pass_frames = 256;
  // Per session: the labelled frames training keeps decoded at the model size (84 x 84 RGB:
  // 21 KB each, so 64 MiB hold ~3,200 frames, every frame of ~1,600 labels); the rest are
  // read from the database when a minibatch draws them. See services/reward/training_frames.h.
  size_t training_frame_cache_bytes = size_t{64} << 20;
  // The cores model compute may use, shared by every session (inference and training); null
  // runs each encoder pass and update on the calling thread alone. Not owned.
  ComputePool* compute_pool = nullptr;
  // Per session: the recent rewards and frames of each env the inspector shows (off by
  // default: the server turns it on with its inspector).
  RewardTraceLimits reward_trace;
};

}  // namespace ar3l::reward

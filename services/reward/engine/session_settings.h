// Everything that defines one reward session: its goal, the reward rule, the models, the
// query and training schedule and the replay capacity. Stored as text in the sessions table.
#pragma once

#include <cstdint>
#include <string>

#include "common/status.h"
#include "services/reward/dual_rule.h"
#include "services/reward/model_config.h"

namespace ar3l::reward {

// How the sampler chooses query pairs (SessionConfig.query_strategy).
enum class QueryStrategy { kUniform, kDisagreement, kEntropy };
// "uniform", "disagreement", "entropy" (as stored with each query).
const char* QueryStrategyName(QueryStrategy strategy);

struct SessionSettings {
  std::string goal;
  RewardRule rule;    // alpha 0.5, tau 0.52, k 16
  ModelConfig model;  // backbone, input size, ensemble size, learning rate, batch, seed

  uint32_t pairs_per_1000_steps = 50;    // VLM queries sampled per 1000 env steps
  uint32_t updates_per_1000_steps = 50;  // gradient updates per 1000 env steps (with labels)
  uint32_t replay_episodes = 1000;       // replay capacity: episodes ...
  uint64_t replay_bytes = 256ull << 20;  // ... and bytes of compressed frames
  // Share of frames kept in the replay buffer, each independently: the held set stays a
  // uniform sample of (episode, step) while compression costs only this share of frames.
  double replay_keep_fraction = 0.1;
  uint32_t query_image_max_side = 512;  // frames sent to the VLM are shrunk to this (0: as is)
  bool query_image_jpeg = false;        // re-encode shrunk query frames as JPEG (else PNG)
  uint32_t query_image_jpeg_quality = 90;
  uint32_t checkpoint_every_versions = 10;
  uint32_t keep_checkpoints = 3;  // newest checkpoints kept in the database
  bool frozen = false;            // inference only: no sampling, no training

  // Query selection (query_sampler.h): the strategy, candidate pairs scored per query, and the
  // share of queries an active strategy still draws uniformly.
  QueryStrategy query_strategy = QueryStrategy::kUniform;
  uint32_t query_candidates = 10;
  double query_uniform_share = 0.2;
  // The audit set and the promotion gate (online_trainer.h). Settings stored before these
  // existed read as audit_fraction 0 (no audit set), so restored sessions train as before.
  double audit_fraction = 0.1;
  bool promotion_gate = false;
  double promotion_margin = 0.02;

  Status Validate() const;
  std::string ToText() const;  // "key=value" lines
  static StatusOr<SessionSettings> FromText(const std::string& text);
};

}  // namespace ar3l::reward

// Which frames a session asks the VLM about. Two halves with one owner each:
//  * Admit, on the callers' threads once a frame has been rewarded: whether to keep it (and
//    in what form) for later queries;
//  * SampleQueries, on the session's worker thread: draws pairs of kept frames and writes
//    each pair, with both frames as the VLM will see them, as a PENDING query to storage.
// The session only calls this interface; the replay sampler below implements the uniform and
// the active strategies. Implementations are thread-safe.
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include "common/image.h"
#include "common/status.h"
#include "services/reward/compute_pool.h"
#include "services/reward/engine/model_snapshot.h"
#include "services/reward/engine/pass_scoring.h"
#include "services/reward/engine/session_counters.h"
#include "services/reward/engine/session_settings.h"
#include "services/reward/engine/unix_ms_clock.h"
#include "storage/database.h"

namespace ar3l::reward {

class QuerySampler {
 public:
  virtual ~QuerySampler() = default;

  // `obs` has just been rewarded with `rewards` (what the models said of it, for strategies
  // that pick by it); `model_rgb` is its frame as the encoders saw it (HWC RGB8 at the model
  // input size; null when not at hand). The bytes are only read during the call.
  virtual void Admit(const ObservationView& obs, const RewardValues& rewards,
                     const uint8_t* model_rgb) = 0;
  // Writes up to `pairs` new queries (fewer when too few distinct frames are held). Returns a
  // storage error, which ends the round.
  virtual Status SampleQueries(uint64_t pairs) = 0;
  // Fills queries_sampled, queries_sampled_active, query_candidates_scored,
  // query_scoring_seconds and replay_*.
  virtual void AddCounters(SessionCounters* counters) const = 0;
};

// The replay sampler: each rewarded frame is kept with probability replay_keep_fraction in a
// ReplayBuffer (raw frames compressed as PNG or JPEG at query_image_max_side, PNG/JPEG kept as
// sent). A query's two frames are drawn uniformly over the held (episode, step) positions (a
// byte-identical pair is drawn again, 8 attempts per pair) and shrunk to query_image_max_side.
// Under settings.query_strategy DISAGREEMENT or ENTROPY, each query is still uniform with
// probability query_uniform_share; the others are chosen together: query_candidates uniform
// candidate pairs per query, their distinct frames (kept at the model input size beside their
// compressed bytes since admission, so scoring decodes nothing) encoded by the current
// snapshot of `models` in one pass (on `pool` at background priority, so live
// inference goes first), scored (candidate_scoring.h), and the highest-scoring distinct pairs
// written, each with its strategy and score. Draws are seeded by settings.model.seed.
// At most 16 active queries are scored per encoder pass. `models` is read only under an active
// strategy (null: active queries are drawn uniformly).
std::unique_ptr<QuerySampler> NewReplayQuerySampler(std::string session_id,
                                                    const SessionSettings& settings,
                                                    storage::Database* db, DecodeLimits decode,
                                                    UnixMsClock clock, const ModelSnapshot* models,
                                                    ComputePool* pool);

}  // namespace ar3l::reward

// Inference side of a session's reward models: an immutable snapshot of both ensembles.
// LibTorch stays behind the pointer, so callers (the engine, the gRPC handlers) need no
// LibTorch headers. Encode/Compare/Evaluate are safe to call from many threads at once.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "common/status.h"
#include "services/reward/comparison_heads.h"
#include "services/reward/compute_pool.h"
#include "services/reward/dual_rule.h"
#include "services/reward/model_config.h"

namespace ar3l::reward {

namespace nn {
struct ModelSet;
struct PackedEncoders;
}  // namespace nn
class PreferenceTrainer;

struct TrainingMetrics {
  uint64_t updates = 0;      // gradient updates applied so far (all members step together)
  uint64_t labels_used = 0;  // labelled pairs in the training set at the last update
  double absolute_loss = 0, absolute_accuracy = 0;  // means over the last Train() call
  double relative_loss = 0, relative_accuracy = 0;
  // Accuracy on the session's audit set (labels never trained on), when this version was
  // measured on one: audit_pairs > 0. Kept in the checkpoint row's metrics JSON, not in the
  // checkpoint bytes (their format is unchanged), so a restored version is measured again.
  uint64_t audit_pairs = 0;
  double audit_absolute_accuracy = 0, audit_relative_accuracy = 0;
  // Pairs the label-noise filter (ModelConfig::noise_filter_quantile) currently gives weight
  // 0 in each model's loss; 0 with the filter off or still warming up. Not in checkpoints.
  uint64_t noise_flagged_absolute = 0, noise_flagged_relative = 0;
  std::string ToJson() const;
};

// Output of one encoding pass: every frame through every member of both ensembles, once.
struct EncodedFrames {
  int count = 0;
  int embedding_width = 0;          // ensemble_size * embedding_dim
  std::vector<float> absolute;      // [count] mean of the members' tanh scores
  std::vector<float> absolute_std;  // [count] their population standard deviation
  std::vector<float> absolute_members;  // [count, members] each member's tanh score
  std::vector<float> embeddings;    // [count, embedding_width] relative embeddings, frame-major
  const float* embedding(int i) const { return embeddings.data() + size_t(i) * embedding_width; }
};

// Forward = softmax(f(earlier, later)), backward = softmax(f(later, earlier)), both from the
// member-averaged logits; the spreads are the population standard deviations over members of
// each member's own softmax P(later is better) in that order.
using Comparison = PairComparison;

struct PairAccuracy {
  double absolute = 0;  // over pairs labelled 0 or 1
  double relative = 0;  // over all pairs, -1 counted as class 0
  int64_t absolute_pairs = 0;
  int64_t relative_pairs = 0;
};

// One encoder pass under way (RewardModels::StartEncode): the frames packed on the caller, the
// members of both ensembles handed to a compute pool. Help runs members nobody has started yet
// on the calling thread; Finish waits for every member and gathers the result. The models and
// the frames must outlive it; destroying it unfinished waits for its members.
class EncoderPass {
 public:
  ~EncoderPass();
  EncoderPass(const EncoderPass&) = delete;
  EncoderPass& operator=(const EncoderPass&) = delete;
  void Help();
  bool HelpOnce();        // one member nobody has started; false when none was left
  bool Finished() const;  // every member has returned (Finish will not wait)
  StatusOr<EncodedFrames> Finish();

 private:
  friend class RewardModels;
  struct State;
  explicit EncoderPass(std::unique_ptr<State> state);
  std::unique_ptr<State> state_;
};

class RewardModels {
 public:
  ~RewardModels();
  RewardModels(const RewardModels&) = delete;
  RewardModels& operator=(const RewardModels&) = delete;

  // Freshly initialised models (version 0), seeded by config.seed.
  static StatusOr<std::unique_ptr<RewardModels>> Create(const ModelConfig& config);
  // Parses a checkpoint. When `expected` is given, its architecture must match the
  // checkpoint's (INVALID_ARGUMENT naming the field otherwise).
  static StatusOr<std::unique_ptr<RewardModels>> Deserialize(const std::string& bytes,
                                                             const ModelConfig* expected);

  const ModelConfig& config() const;
  // What Encode computes in: config().inference_precision, or fp32 where this machine lacks it
  // (a session restored on another CPU) or the backbone has no packed path.
  InferencePrecision inference_precision() const;
  uint64_t version() const { return version_; }
  const TrainingMetrics& metrics() const { return metrics_; }
  int frame_floats() const;     // 3 * input_height * input_width
  int embedding_width() const;  // ensemble_size * embedding_dim

  // frames: [count, 3, H, W] floats in [0, 1], H x W = the model input size. With a pool, the
  // members of both ensembles run on its threads at once; without, on this thread.
  StatusOr<EncodedFrames> Encode(const float* frames, int count, ComputePool* pool = nullptr) const;
  // Encode in steps, so that the caller can work on something else while the pool's helpers
  // run the members: Start, then Help (the caller's share) and Finish. Without a pool the
  // members all run in Help.
  StatusOr<std::unique_ptr<EncoderPass>> StartEncode(
      const float* frames, int count, ComputePool* pool,
      ComputePool::Priority priority = ComputePool::Priority::kNormal) const;
  // earlier/later: [count, embedding_width] embeddings from Encode (any order of frames).
  StatusOr<std::vector<Comparison>> Compare(const float* earlier, const float* later,
                                            int count) const;
  // Held-out accuracy on labelled pairs: first/second [count, 3, H, W], labels in {-1, 0, 1}.
  StatusOr<PairAccuracy> Evaluate(const float* first, const float* second, const int* labels,
                                  int count) const;

  // Attaches this version's audit-set accuracy to its metrics. Only before the snapshot is
  // shared (published): snapshots are immutable once readers hold them.
  void RecordAudit(const PairAccuracy& audit);

  // Both ensembles, the config, the version and the metrics as bytes. Round trips exactly.
  StatusOr<std::string> Serialize() const;
  std::unique_ptr<RewardModels> Clone() const;

 private:
  friend class PreferenceTrainer;
  RewardModels(std::unique_ptr<nn::ModelSet> nets, uint64_t version, TrainingMetrics metrics);

  std::unique_ptr<nn::ModelSet> nets_;
  std::unique_ptr<nn::PackedEncoders> packed_;  // fast CNN inference path, when available
  ComparisonHeads heads_;                       // the relative heads with batch-independent sums
  uint64_t version_ = 0;
  TrainingMetrics metrics_;
};

// Whether this machine runs `precision` natively (bf16: LibTorch with oneDNN and the CPU's
// AVX-512 BF16 instructions). Sessions asking for one it lacks are refused at creation.
bool InferencePrecisionSupported(InferencePrecision precision);

// Gives LibTorch's intra-op pool `intra_op_threads` threads and OpenBLAS `blas_threads`
// (default 1), so the two pools do not oversubscribe the cores, and keeps large activation
// buffers in the heap between calls. Call once at start-up. Serving uses 1 and spreads the
// members over a ComputePool instead (see compute_pool.h).
void ConfigureComputeThreads(int intra_op_threads, int blas_threads = 1);

}  // namespace ar3l::reward

// The shape and training settings of one session's reward models. Torch-free so that the
// service layer, storage and checkpoints can carry it without LibTorch headers.
#pragma once

#include <cstdint>
#include <string>

#include "common/status.h"

namespace ar3l::reward {

enum class Backbone { kCnn, kResNet18 };
const char* BackboneName(Backbone backbone);  // "cnn" | "resnet18"
StatusOr<Backbone> ParseBackbone(const std::string& name);

// The number format of a snapshot's inference encoders (training is always fp32). kBf16: the
// CNN encoders' convolutions in bfloat16 through oneDNN (weights packed once per snapshot,
// activations bf16 between layers, accumulation in fp32 as oneDNN does it), the heads and
// comparisons in fp32; measured in docs/benchmarks.md ("Inference precision").
enum class InferencePrecision { kFp32, kBf16 };
const char* InferencePrecisionName(InferencePrecision precision);               // "fp32" | "bf16"
StatusOr<InferencePrecision> ParseInferencePrecision(const std::string& name);  // "" = fp32

struct ModelConfig {
  // Architecture: a checkpoint only loads into a model whose architecture fields match.
  Backbone backbone = Backbone::kCnn;
  int input_width = 84;
  int input_height = 84;
  int ensemble_size = 3;
  int embedding_dim = 128;  // relative (Siamese) embedding width
  int head_hidden = 64;     // relative comparison head: 2*embedding_dim -> head_hidden -> 2

  // Training.
  double learning_rate = 3e-4;
  int batch_size = 32;  // pairs per gradient update, per ensemble member
  uint64_t seed = 0;
  // Label-noise handling (label_noise_filter.h): after noise_filter_warmup_updates updates,
  // the share noise_filter_quantile of pairs with the highest loss under each ensemble gets
  // weight 0 in that model's loss, re-chosen after every update. 0 = off (the default).
  double noise_filter_quantile = 0;       // [0, 0.5]
  int noise_filter_warmup_updates = 100;  // 0..100000000
  // Relative-model minibatch augmentation (training_frames.h PairAugmentation), all off by
  // default; measured on the paper's pairs and demos in docs/benchmarks.md ("Relative reward
  // calibration"). Written to ToText only when set, so default configs keep their text.
  // Extra near-identical pairs labelled equal, 0..1 of each minibatch. 0.25 is the measured
  // choice: Spearman of the cumulative relative reward along 3 demos, k 16, from 0.37 to 0.83
  // (worst seed -0.94 -> 0.71), held-out accuracy 0.853 -> 0.835.
  double relative_equal_fraction = 0;
  // Measured and not recommended (kept so the benchmark's rows reproduce): both orders made
  // the symmetric check fire on noise (milk_cow accuracy 0.73 -> 0.62), shifts hid the rope.
  bool relative_swap_orders = false;  // each pair in a random order, label flipped
  int relative_shift_pixels = 0;      // random shift of each image, 0..16 pixels

  // Inference. Not architecture: a checkpoint loads whatever the session infers with, and a
  // restored snapshot follows the session's setting. Written to ToText only when not fp32.
  InferencePrecision inference_precision = InferencePrecision::kFp32;

  Status Validate() const;
  // Canonical "key=value;..." text of the architecture fields, used to check checkpoints.
  std::string ArchitectureKey() const;
  // Full canonical text (architecture + training) and its inverse.
  std::string ToText() const;
  static StatusOr<ModelConfig> FromText(const std::string& text);
  // The first architecture field that differs, e.g. "ensemble_size: checkpoint 5, session 3"
  // with other_name = "checkpoint" and this_name = "session"; empty when they match.
  std::string ArchitectureMismatch(const ModelConfig& other,
                                   const std::string& other_name = "other",
                                   const std::string& this_name = "this") const;
};

// Spatial output size of the paper's CNN for one input side; <= 0 when the input is too small.
int CnnOutputSide(int input_side);

}  // namespace ar3l::reward

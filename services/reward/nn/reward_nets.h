// The absolute and relative (Siamese) reward networks and their ensembles (LibTorch).
// Shapes: N frames, M ensemble members, E embedding width, images [N, 3, H, W] in [0, 1].
#pragma once

#include <torch/nn/module.h>
#include <torch/nn/modules/container/modulelist.h>
#include <torch/nn/modules/linear.h>
#include <torch/nn/pimpl.h>

#include "services/reward/model_config.h"
#include "services/reward/nn/encoders.h"

namespace ar3l::reward::nn {

// Encoder -> Linear(flat -> 1) -> tanh: one score per frame in (-1, 1).
class AbsoluteNetImpl : public torch::nn::Module {
 public:
  explicit AbsoluteNetImpl(const ModelConfig& config);
  torch::Tensor forward(torch::Tensor images);  // [N,3,H,W] -> [N]
  torch::Tensor score(torch::Tensor features);  // encoder output [N,flat] -> [N]
  const EncoderImpl& encoder() const { return *encoder_; }
  const torch::nn::Linear& head_layer() const { return head_; }

 private:
  std::shared_ptr<EncoderImpl> encoder_;
  torch::nn::Linear head_{nullptr};
};
TORCH_MODULE(AbsoluteNet);

// Shared encoder + Linear(flat -> E) + tanh per image; concat(e_first, e_second) ->
// Linear(2E -> hidden) -> ReLU -> Linear(hidden -> 2). Class 1 = "second is better".
class SiameseNetImpl : public torch::nn::Module {
 public:
  explicit SiameseNetImpl(const ModelConfig& config);
  torch::Tensor embed(torch::Tensor images);             // [N,3,H,W] -> [N,E]
  torch::Tensor embed_features(torch::Tensor features);  // [N,flat] -> [N,E]
  const EncoderImpl& encoder() const { return *encoder_; }
  torch::Tensor compare(torch::Tensor first, torch::Tensor second);  // [N,E] x2 -> [N,2] logits
  torch::Tensor forward(torch::Tensor first_images, torch::Tensor second_images);
  // The comparison head's layers (read by ComparisonHeads for batch-independent inference).
  const torch::nn::Linear& embedding_layer() const { return embedding_; }
  const torch::nn::Linear& hidden_layer() const { return hidden_; }
  const torch::nn::Linear& logits_layer() const { return logits_; }

 private:
  std::shared_ptr<EncoderImpl> encoder_;
  torch::nn::Linear embedding_{nullptr}, hidden_{nullptr}, logits_{nullptr};
};
TORCH_MODULE(SiameseNet);

class AbsoluteEnsembleImpl : public torch::nn::Module {
 public:
  explicit AbsoluteEnsembleImpl(const ModelConfig& config);
  torch::Tensor member_scores(torch::Tensor images);  // [N,3,H,W] -> [M,N]
  torch::Tensor forward(torch::Tensor images);        // [N,3,H,W] -> [N], mean of members
  AbsoluteNet member(size_t i) const { return members_->ptr<AbsoluteNetImpl>(i); }
  size_t size() const { return members_->size(); }

 private:
  torch::nn::ModuleList members_;
};
TORCH_MODULE(AbsoluteEnsemble);

class RelativeEnsembleImpl : public torch::nn::Module {
 public:
  explicit RelativeEnsembleImpl(const ModelConfig& config);
  torch::Tensor embed(torch::Tensor images);  // [N,3,H,W] -> [M,N,E]
  // Logits averaged over members BEFORE any softmax: [M,N,E] x2 -> [N,2].
  torch::Tensor compare(torch::Tensor first, torch::Tensor second);
  SiameseNet member(size_t i) const { return members_->ptr<SiameseNetImpl>(i); }
  size_t size() const { return members_->size(); }

 private:
  torch::nn::ModuleList members_;
};
TORCH_MODULE(RelativeEnsemble);

// Re-initialises every parameter from `seed` (PyTorch's default Linear/Conv scheme, BatchNorm
// to identity) with a private generator, so runs are reproducible without global state.
void ResetParameters(torch::nn::Module& module, uint64_t seed);

// Copies parameters and buffers of `from` into `to` (same architecture).
void CopyState(const torch::nn::Module& from, torch::nn::Module& to);

struct LossAndAccuracy {
  torch::Tensor loss;  // scalar, differentiable; 0 when no pair counts
  int64_t correct = 0;
  int64_t counted = 0;
  // Only when the loss was given weights: each pair's own loss, [B] float, detached; NaN for
  // pairs that do not count (the absolute loss's y = -1).
  torch::Tensor per_pair;
};

// Bradley-Terry cross-entropy on [r(first), r(second)] with labels y in {-1, 0, 1}
// (1 = second better); pairs with y = -1 are masked out. Scores: [B]; labels: [B] int64.
// `weights` ([B] float, >= 0), when given, makes the loss the weighted mean of the pairs'
// losses (0 when the counted pairs' weights sum to 0) and fills `per_pair`; accuracy still
// counts every pair. Without weights the loss is the plain mean, computed as before.
LossAndAccuracy BradleyTerryLoss(const torch::Tensor& first_scores,
                                 const torch::Tensor& second_scores, const torch::Tensor& labels,
                                 const torch::Tensor& weights = torch::Tensor());

// Two-class cross-entropy on [B,2] logits; y = -1 counts as class 0 ("not better").
// `weights` as for BradleyTerryLoss.
LossAndAccuracy RelativeLoss(const torch::Tensor& logits, const torch::Tensor& labels,
                             const torch::Tensor& weights = torch::Tensor());

}  // namespace ar3l::reward::nn

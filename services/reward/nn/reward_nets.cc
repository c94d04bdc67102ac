#include "services/reward/nn/reward_nets.h"

#include <ATen/CPUGeneratorImpl.h>
#include <torch/nn/functional/activation.h>
#include <torch/nn/functional/loss.h>

#include <cmath>

namespace ar3l::reward::nn {
namespace F = torch::nn::functional;

AbsoluteNetImpl::AbsoluteNetImpl(const ModelConfig& config) {
  encoder_ = register_module("encoder", MakeEncoder(config));
  head_ = register_module("head", torch::nn::Linear(encoder_->output_dim(), 1));
}

torch::Tensor AbsoluteNetImpl::forward(torch::Tensor images) {
  return score(encoder_->forward(images));
}

torch::Tensor AbsoluteNetImpl::score(torch::Tensor features) {
  return torch::tanh(head_(features)).squeeze(1);
}

SiameseNetImpl::SiameseNetImpl(const ModelConfig& config) {
  encoder_ = register_module("encoder", MakeEncoder(config));
  embedding_ =
      register_module("embedding", torch::nn::Linear(encoder_->output_dim(), config.embedding_dim));
  hidden_ =
      register_module("hidden", torch::nn::Linear(2 * config.embedding_dim, config.head_hidden));
  logits_ = register_module("logits", torch::nn::Linear(config.head_hidden, 2));
}

torch::Tensor SiameseNetImpl::embed(torch::Tensor images) {
  return embed_features(encoder_->forward(images));
}

torch::Tensor SiameseNetImpl::embed_features(torch::Tensor features) {
  return torch::tanh(embedding_(features));
}

torch::Tensor SiameseNetImpl::compare(torch::Tensor first, torch::Tensor second) {
  return logits_(F::relu(hidden_(torch::cat({first, second}, /*dim=*/1))));
}

torch::Tensor SiameseNetImpl::forward(torch::Tensor first_images, torch::Tensor second_images) {
  return compare(embed(first_images), embed(second_images));
}

AbsoluteEnsembleImpl::AbsoluteEnsembleImpl(const ModelConfig& config) {
  members_ = register_module("members", torch::nn::ModuleList());
  for (int i = 0; i < config.ensemble_size; ++i) members_->push_back(AbsoluteNet(config));
}

torch::Tensor AbsoluteEnsembleImpl::member_scores(torch::Tensor images) {
  std::vector<torch::Tensor> scores;
  scores.reserve(size());
  for (size_t i = 0; i < size(); ++i) scores.push_back(member(i)->forward(images));
  return torch::stack(scores);
}

torch::Tensor AbsoluteEnsembleImpl::forward(torch::Tensor images) {
  return member_scores(images).mean(0);
}

RelativeEnsembleImpl::RelativeEnsembleImpl(const ModelConfig& config) {
  members_ = register_module("members", torch::nn::ModuleList());
  for (int i = 0; i < config.ensemble_size; ++i) members_->push_back(SiameseNet(config));
}

torch::Tensor RelativeEnsembleImpl::embed(torch::Tensor images) {
  std::vector<torch::Tensor> embeddings;
  embeddings.reserve(size());
  for (size_t i = 0; i < size(); ++i) embeddings.push_back(member(i)->embed(images));
  return torch::stack(embeddings);
}

torch::Tensor RelativeEnsembleImpl::compare(torch::Tensor first, torch::Tensor second) {
  torch::Tensor sum;
  for (size_t i = 0; i < size(); ++i) {
    torch::Tensor logits = member(i)->compare(first[i], second[i]);
    sum = sum.defined() ? sum + logits : logits;
  }
  return sum / static_cast<double>(size());
}

namespace {

// PyTorch's default scheme for one layer: U(-1/sqrt(fan_in), +1/sqrt(fan_in)) for weight and
// bias; normalisation layers (1-D weight) start as the identity.
void ResetLayer(torch::nn::Module& layer, at::Generator& generator) {
  auto params = layer.named_parameters(/*recurse=*/false);
  torch::Tensor* weight = params.find("weight");
  torch::Tensor* bias = params.find("bias");
  if (weight == nullptr) return;
  if (weight->dim() == 1) {
    weight->fill_(1.0);
    if (bias != nullptr) bias->zero_();
    return;
  }
  const double fan_in = static_cast<double>(weight->numel() / weight->size(0));
  const double bound = 1.0 / std::sqrt(fan_in);
  weight->uniform_(-bound, bound, generator);
  if (bias != nullptr) bias->uniform_(-bound, bound, generator);
}

}  // namespace

void ResetParameters(torch::nn::Module& module, uint64_t seed) {
  torch::NoGradGuard no_grad;
  at::Generator generator = at::detail::createCPUGenerator(seed);
  ResetLayer(module, generator);
  for (const auto& sub : module.modules(/*include_self=*/false)) ResetLayer(*sub, generator);
}

void CopyState(const torch::nn::Module& from, torch::nn::Module& to) {
  torch::NoGradGuard no_grad;
  auto source_params = from.named_parameters();
  for (auto& item : to.named_parameters()) item.value().copy_(source_params[item.key()]);
  auto source_buffers = from.named_buffers();
  for (auto& item : to.named_buffers()) item.value().copy_(source_buffers[item.key()]);
}

namespace {

// The weighted mean of per-pair losses `losses` [K] with weights [K]; exactly 0 (graph kept)
// when the weights sum to 0.
torch::Tensor WeightedMean(const torch::Tensor& losses, const torch::Tensor& weights) {
  return (losses * weights).sum() / weights.sum().clamp_min(1e-12);
}

}  // namespace

LossAndAccuracy BradleyTerryLoss(const torch::Tensor& first_scores,
                                 const torch::Tensor& second_scores, const torch::Tensor& labels,
                                 const torch::Tensor& weights) {
  LossAndAccuracy out;
  const torch::Tensor keep = labels >= 0;
  out.counted = keep.sum().item<int64_t>();
  if (weights.defined()) {
    out.per_pair = torch::full({labels.size(0)}, std::nanf(""), torch::kFloat32);
  }
  if (out.counted == 0) {
    out.loss = (first_scores.sum() + second_scores.sum()) * 0.0;  // keeps the graph connected
    return out;
  }
  const torch::Tensor logits = torch::stack({first_scores, second_scores}, 1).index({keep});
  const torch::Tensor targets = labels.index({keep});
  if (weights.defined()) {
    const torch::Tensor losses =
        F::cross_entropy(logits, targets, F::CrossEntropyFuncOptions().reduction(torch::kNone));
    out.loss = WeightedMean(losses, weights.index({keep}));
    out.per_pair.index_put_({keep}, losses.detach());
  } else {
    out.loss = F::cross_entropy(logits, targets);
  }
  out.correct = (logits.argmax(1) == targets).sum().item<int64_t>();
  return out;
}

LossAndAccuracy RelativeLoss(const torch::Tensor& logits, const torch::Tensor& labels,
                             const torch::Tensor& weights) {
  LossAndAccuracy out;
  const torch::Tensor targets = labels.clamp_min(0);  // -1 (equal/unsure) -> class 0
  if (weights.defined()) {
    const torch::Tensor losses =
        F::cross_entropy(logits, targets, F::CrossEntropyFuncOptions().reduction(torch::kNone));
    out.loss = WeightedMean(losses, weights);
    out.per_pair = losses.detach().to(torch::kFloat32).contiguous();
  } else {
    out.loss = F::cross_entropy(logits, targets);
  }
  out.correct = (logits.argmax(1) == targets).sum().item<int64_t>();
  out.counted = labels.size(0);
  return out;
}

}  // namespace ar3l::reward::nn

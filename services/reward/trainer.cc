#include "services/reward/trainer.h"

#include <torch/optim/adam.h>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <random>

#include "services/reward/compute_pool.h"
#include "services/reward/nn/model_set.h"
#include "services/reward/torch_errors.h"

namespace ar3l::reward {

// One member's private pass over the pairs: a permutation, consumed batch by batch and
// reshuffled when used up, so every member sees its own order.
struct MemberShuffle {
  std::mt19937_64 rng;
  std::vector<int64_t> order;
  size_t next = 0;

  std::vector<int64_t> Draw(size_t pair_count, size_t batch) {
    std::vector<int64_t> picked;
    picked.reserve(batch);
    while (picked.size() < std::min(batch, pair_count)) {
      if (next >= order.size() || order.size() != pair_count) {
        order.resize(pair_count);
        std::iota(order.begin(), order.end(), 0);
        std::shuffle(order.begin(), order.end(), rng);
        next = 0;
      }
      picked.push_back(order[next++]);
    }
    return picked;
  }
};

struct PreferenceTrainer::State {
  nn::ModelSet nets;
  torch::optim::Adam absolute_optimizer;
  torch::optim::Adam relative_optimizer;
  std::vector<MemberShuffle> absolute_shuffles, relative_shuffles;

  explicit State(const ModelConfig& config)
      : nets(config),
        absolute_optimizer(nets.absolute->parameters(),
                           torch::optim::AdamOptions(config.learning_rate)),
        relative_optimizer(nets.relative->parameters(),
                           torch::optim::AdamOptions(config.learning_rate)) {
    for (int i = 0; i < config.ensemble_size; ++i) {
      absolute_shuffles.push_back({std::mt19937_64(config.seed * 7919 + 2 * i), {}, 0});
      relative_shuffles.push_back({std::mt19937_64(config.seed * 7919 + 2 * i + 1), {}, 0});
    }
    nets.SetTraining(true);
  }
};

namespace {

uint8_t Quantize(float v) {
  return static_cast<uint8_t>(std::lround(std::clamp(v, 0.0f, 1.0f) * 255.0f));
}

// Rows `index` of an [pairs, 3, H, W] uint8 buffer as float images in [0, 1].
torch::Tensor GatherImages(const std::vector<uint8_t>& pixels, const torch::Tensor& index,
                           const ModelConfig& c) {
  const int64_t pairs =
      static_cast<int64_t>(pixels.size()) / (3LL * c.input_height * c.input_width);
  const torch::Tensor all =
      torch::from_blob(const_cast<uint8_t*>(pixels.data()),
                       {pairs, 3, c.input_height, c.input_width}, torch::kUInt8);
  return all.index_select(0, index).to(torch::kFloat32).div_(255.0);
}

struct StepTotals {
  double loss = 0;
  int64_t correct = 0, counted = 0;
  void Add(const nn::LossAndAccuracy& r) {
    loss += r.loss.item<double>();
    correct += r.correct;
    counted += r.counted;
  }
};

}  // namespace

PreferenceTrainer::PreferenceTrainer(std::unique_ptr<State> state, uint64_t version,
                                     TrainingMetrics metrics)
    : state_(std::move(state)), version_(version), metrics_(metrics) {}

PreferenceTrainer::~PreferenceTrainer() = default;

StatusOr<std::unique_ptr<PreferenceTrainer>> PreferenceTrainer::Create(const ModelConfig& config) {
  AR3L_RETURN_IF_ERROR(config.Validate());
  try {
    return std::unique_ptr<PreferenceTrainer>(
        new PreferenceTrainer(std::make_unique<State>(config), 0, TrainingMetrics{}));
  } catch (const std::exception& e) {
    return InternalError(std::string("creating trainer: ") + e.what());
  }
}

StatusOr<std::unique_ptr<PreferenceTrainer>> PreferenceTrainer::FromModels(
    const RewardModels& models) {
  try {
    auto state = std::make_unique<State>(models.config());
    nn::CopyState(*models.nets_->absolute, *state->nets.absolute);
    nn::CopyState(*models.nets_->relative, *state->nets.relative);
    return std::unique_ptr<PreferenceTrainer>(
        new PreferenceTrainer(std::move(state), models.version(), models.metrics()));
  } catch (const std::exception& e) {
    return InternalError("creating trainer from models: " + ExceptionLine(e));
  }
}

const ModelConfig& PreferenceTrainer::config() const { return state_->nets.config; }

int PreferenceTrainer::frame_floats() const {
  return 3 * config().input_height * config().input_width;
}

Status PreferenceTrainer::AddPair(const float* first, const float* second, int label) {
  if (first == nullptr || second == nullptr) return InvalidArgumentError("pair: missing image");
  if (label < -1 || label > 1) {
    return InvalidArgumentError("pair: label " + std::to_string(label) + " is not -1, 0 or 1");
  }
  const int n = frame_floats();
  // Check both images before appending either, so a rejected pair leaves nothing behind.
  for (const float* image : {first, second}) {
    if (!std::all_of(image, image + n, [](float v) { return std::isfinite(v); })) {
      return InvalidArgumentError("pair: non-finite pixel value");
    }
  }
  for (const auto& [image, pixels] :
       {std::pair{first, &first_pixels_}, {second, &second_pixels_}}) {
    const size_t start = pixels->size();
    pixels->resize(start + n);
    std::transform(image, image + n, pixels->begin() + start, Quantize);
  }
  labels_.push_back(label);
  return Status::Ok();
}

StatusOr<TrainingMetrics> PreferenceTrainer::Train(int updates, ComputePool* pool) {
  if (updates <= 0) return InvalidArgumentError("train: updates must be positive");
  if (labels_.empty()) return FailedPreconditionError("train: no labelled pairs yet");
  const ModelConfig& c = config();
  const int members = c.ensemble_size;
  const torch::Tensor all_labels =
      torch::from_blob(labels_.data(), {static_cast<int64_t>(labels_.size())}, torch::kInt32)
          .to(torch::kLong);
  // Task m < M: absolute member m, Bradley-Terry on its own minibatch (both images in one
  // pass); task M + m: relative member m, cross-entropy on the comparison head. Members share
  // no parameters, so each backward touches only its own member's gradients and the tasks
  // can run at once; the optimisers then step every member together.
  auto member_step = [&](int task) {
    const int m = task % members;
    const bool is_absolute = task < members;
    MemberShuffle& shuffle =
        is_absolute ? state_->absolute_shuffles[m] : state_->relative_shuffles[m];
    const torch::Tensor index =
        torch::tensor(shuffle.Draw(labels_.size(), c.batch_size), torch::kLong);
    const int64_t b = index.size(0);
    const torch::Tensor images =
        torch::cat({GatherImages(first_pixels_, index, c), GatherImages(second_pixels_, index, c)});
    const torch::Tensor labels = all_labels.index_select(0, index);
    nn::LossAndAccuracy result;
    if (is_absolute) {
      const torch::Tensor scores = state_->nets.absolute->member(m)->forward(images);
      result = nn::BradleyTerryLoss(scores.slice(0, 0, b), scores.slice(0, b), labels);
    } else {
      auto siamese = state_->nets.relative->member(m);
      const torch::Tensor embeddings = siamese->embed(images);
      result = nn::RelativeLoss(siamese->compare(embeddings.slice(0, 0, b), embeddings.slice(0, b)),
                                labels);
    }
    result.loss.backward();
    return result;
  };
  StepTotals absolute, relative;
  try {
    std::vector<nn::LossAndAccuracy> results(2 * members);
    for (int step = 0; step < updates; ++step) {
      state_->absolute_optimizer.zero_grad();
      state_->relative_optimizer.zero_grad();
      RunTasks(pool, 2 * members, [&](int task) { results[task] = member_step(task); });
      state_->absolute_optimizer.step();
      state_->relative_optimizer.step();
      for (int m = 0; m < members; ++m) {
        absolute.Add(results[m]);
        relative.Add(results[members + m]);
      }
    }
  } catch (const std::exception& e) {
    return InternalError(std::string("train: ") + e.what());
  }
  const double member_steps = double(updates) * c.ensemble_size;
  metrics_.updates += updates;
  metrics_.labels_used = labels_.size();
  metrics_.absolute_loss = absolute.loss / member_steps;
  metrics_.absolute_accuracy = absolute.counted ? double(absolute.correct) / absolute.counted : 0;
  metrics_.relative_loss = relative.loss / member_steps;
  metrics_.relative_accuracy = relative.counted ? double(relative.correct) / relative.counted : 0;
  return metrics_;
}

std::unique_ptr<RewardModels> PreferenceTrainer::Snapshot() {
  auto nets = std::make_unique<nn::ModelSet>(config());
  nn::CopyState(*state_->nets.absolute, *nets->absolute);
  nn::CopyState(*state_->nets.relative, *nets->relative);
  return std::unique_ptr<RewardModels>(new RewardModels(std::move(nets), ++version_, metrics_));
}

}  // namespace ar3l::reward

#include "services/reward/trainer.h"

#include <torch/optim/adam.h>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <random>

#include "services/reward/compute_pool.h"
#include "services/reward/label_noise_filter.h"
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
  LabelNoiseFilter noise;  // off unless config.noise_filter_quantile > 0

  explicit State(const ModelConfig& config)
      : nets(config),
        absolute_optimizer(nets.absolute->parameters(),
                           torch::optim::AdamOptions(config.learning_rate)),
        relative_optimizer(nets.relative->parameters(),
                           torch::optim::AdamOptions(config.learning_rate)),
        noise(config.noise_filter_quantile,
              static_cast<uint64_t>(config.noise_filter_warmup_updates), config.ensemble_size) {
    for (int i = 0; i < config.ensemble_size; ++i) {
      absolute_shuffles.push_back({std::mt19937_64(config.seed * 7919 + 2 * i), {}, 0});
      relative_shuffles.push_back({std::mt19937_64(config.seed * 7919 + 2 * i + 1), {}, 0});
    }
    nets.SetTraining(true);
  }
};

namespace {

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
    : state_(std::move(state)),
      frames_(std::make_unique<TrainingFrames>(
          3ull * state_->nets.config.input_height * state_->nets.config.input_width, 0, nullptr)),
      version_(version),
      metrics_(metrics) {}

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
  std::vector<uint8_t> quantized(n);
  for (const auto& [image, handles] :
       {std::pair{first, &first_frames_}, {second, &second_frames_}}) {
    std::transform(image, image + n, quantized.begin(), QuantizePixel);
    handles->push_back(frames_->AddInMemory(quantized.data()));
  }
  labels_.push_back(label);
  return Status::Ok();
}

void PreferenceTrainer::UseStoredFrames(size_t cache_bytes, TrainingFrames::Loader loader) {
  frames_ =
      std::make_unique<TrainingFrames>(frames_->frame_bytes(), cache_bytes, std::move(loader));
  first_frames_.clear();
  second_frames_.clear();
  labels_.clear();
  state_->noise.Clear();
}

Status PreferenceTrainer::AddStoredPair(int64_t first_frame_id, int64_t second_frame_id,
                                        int label) {
  if (!frames_->has_loader()) {
    return FailedPreconditionError("pair: stored frames need UseStoredFrames first");
  }
  if (label < -1 || label > 1) {
    return InvalidArgumentError("pair: label " + std::to_string(label) + " is not -1, 0 or 1");
  }
  if (first_frame_id < 1 || second_frame_id < 1) {
    return InvalidArgumentError("pair: frame ids must be >= 1");
  }
  first_frames_.push_back(TrainingFrames::Stored(first_frame_id));
  second_frames_.push_back(TrainingFrames::Stored(second_frame_id));
  labels_.push_back(label);
  return Status::Ok();
}

StatusOr<size_t> PreferenceTrainer::RelabelStoredPair(int64_t first_frame_id,
                                                      int64_t second_frame_id, int label) {
  if (label < -1 || label > 1) {
    return InvalidArgumentError("pair: label " + std::to_string(label) + " is not -1, 0 or 1");
  }
  const TrainingFrames::Handle first = TrainingFrames::Stored(first_frame_id);
  const TrainingFrames::Handle second = TrainingFrames::Stored(second_frame_id);
  size_t changed = 0;
  // A scan: overrules are a person's clicks, a few per minute at most.
  for (size_t i = 0; i < labels_.size(); ++i) {
    if (first_frames_[i] == first && second_frames_[i] == second) {
      labels_[i] = label;
      ++changed;
    }
  }
  return changed;
}

void PreferenceTrainer::DropPairsWith(TrainingFrames::Handle frame) {
  if (state_->noise.enabled()) state_->noise.Resize(labels_.size());
  for (size_t i = 0; i < labels_.size();) {
    if (first_frames_[i] != frame && second_frames_[i] != frame) {
      ++i;
      continue;
    }
    first_frames_[i] = first_frames_.back();
    second_frames_[i] = second_frames_.back();
    labels_[i] = labels_.back();
    if (state_->noise.enabled()) state_->noise.RemoveSwappingLast(i);
    first_frames_.pop_back();
    second_frames_.pop_back();
    labels_.pop_back();
    ++dropped_pairs_;
  }
}

StatusOr<TrainingMetrics> PreferenceTrainer::Train(int updates, ComputePool* pool,
                                                   const std::function<bool()>& should_stop) {
  if (updates <= 0) return InvalidArgumentError("train: updates must be positive");
  if (labels_.empty()) return FailedPreconditionError("train: no labelled pairs yet");
  const ModelConfig& c = config();
  const int members = c.ensemble_size;
  LabelNoiseFilter& noise = state_->noise;
  if (noise.enabled()) noise.Resize(labels_.size());
  // One member's minibatch: [2b, 3, H, W] uint8, first images then second; labels [b].
  // With the noise filter: the pairs' indices and weights [b] (0 = flagged as noisy).
  struct Minibatch {
    torch::Tensor pixels;
    torch::Tensor labels;
    int64_t pairs = 0;
    std::vector<int64_t> index;
    torch::Tensor weights;
  };
  std::vector<Minibatch> minibatches(2 * members);
  PairAugmentation augmentation;
  augmentation.swap_orders = c.relative_swap_orders;
  augmentation.shift_pixels = c.relative_shift_pixels;
  augmentation.equal_fraction = c.relative_equal_fraction;
  std::vector<uint8_t> pixels;  // one augmented relative batch before it becomes a tensor
  // The noise filter's weights for a task's batch of batch.pairs pairs whose first
  // index.size() are the drawn pairs (an augmented batch keeps their places, swapped or
  // shifted, and appends its equal pairs, which get weight 1).
  auto set_noise_weights = [&](int task, const std::vector<int64_t>& index, Minibatch& batch) {
    const int model = task < members ? LabelNoiseFilter::kAbsolute : LabelNoiseFilter::kRelative;
    std::vector<float> weights(batch.pairs, 1.f);
    for (size_t i = 0; i < index.size(); ++i) {
      if (noise.flagged(model, index[i])) weights[i] = 0.f;
    }
    batch.weights = torch::tensor(weights, torch::kFloat32);
    batch.index = index;
  };
  // Draws every task's minibatch and copies its pixels in, on this thread: stored frames
  // come through the loader (a SQLite read and a decode) one at a time anyway. A frame that
  // cannot be loaded drops its pairs, and the update is drawn again without them.
  auto draw_minibatches = [&]() -> Status {
    for (;;) {
      Status failure;
      TrainingFrames::Handle failed = 0;
      for (int task = 0; task < 2 * members && failure.ok(); ++task) {
        const int m = task % members;
        MemberShuffle& shuffle =
            task < members ? state_->absolute_shuffles[m] : state_->relative_shuffles[m];
        const std::vector<int64_t> index = shuffle.Draw(labels_.size(), c.batch_size);
        const int64_t b = static_cast<int64_t>(index.size());
        std::vector<TrainingFrames::Handle> handles(2 * b);
        std::vector<int64_t> labels(b);
        for (int64_t i = 0; i < b; ++i) {
          handles[i] = first_frames_[index[i]];
          handles[b + i] = second_frames_[index[i]];
          labels[i] = labels_[index[i]];
        }
        Minibatch& batch = minibatches[task];
        if (task >= members && augmentation.active()) {
          // The relative member's batch through AugmentPairBatch, with that member's own
          // generator, so the result does not depend on which thread runs the update.
          pixels.resize(2 * b * frames_->frame_bytes());
          failure = frames_->Gather(handles, pixels.data(), &failed);
          if (!failure.ok()) break;
          AugmentPairBatch(augmentation, 3, c.input_height, c.input_width, shuffle.rng, &pixels,
                           &labels);
          batch.pairs = static_cast<int64_t>(labels.size());
          batch.pixels =
              torch::from_blob(pixels.data(), {2 * batch.pairs, 3, c.input_height, c.input_width},
                               torch::kUInt8)
                  .clone();
          batch.labels = torch::tensor(labels, torch::kLong);
          if (noise.enabled()) set_noise_weights(task, index, batch);
          continue;
        }
        batch.pairs = b;
        batch.pixels = torch::empty({2 * b, 3, c.input_height, c.input_width}, torch::kUInt8);
        batch.labels = torch::tensor(labels, torch::kLong);
        if (noise.enabled()) set_noise_weights(task, index, batch);
        failure = frames_->Gather(handles, batch.pixels.data_ptr<uint8_t>(), &failed);
      }
      if (failure.ok()) return Status::Ok();
      DropPairsWith(failed);
      if (labels_.empty()) {
        return FailedPreconditionError("train: no labelled pairs left (" + failure.message() + ")");
      }
    }
  };
  // Task m < M: absolute member m, Bradley-Terry on its own minibatch (both images in one
  // pass); task M + m: relative member m, cross-entropy on the comparison head. Members share
  // no parameters, so each backward touches only its own member's gradients and the tasks
  // can run at once; the optimisers then step every member together.
  auto member_step = [&](int task) {
    const int m = task % members;
    const bool is_absolute = task < members;
    const Minibatch& batch = minibatches[task];
    const int64_t b = batch.pairs;
    const torch::Tensor images = batch.pixels.to(torch::kFloat32).div_(255.0);
    const torch::Tensor& labels = batch.labels;
    nn::LossAndAccuracy result;
    if (is_absolute) {
      const torch::Tensor scores = state_->nets.absolute->member(m)->forward(images);
      result =
          nn::BradleyTerryLoss(scores.slice(0, 0, b), scores.slice(0, b), labels, batch.weights);
    } else {
      auto siamese = state_->nets.relative->member(m);
      const torch::Tensor embeddings = siamese->embed(images);
      result = nn::RelativeLoss(siamese->compare(embeddings.slice(0, 0, b), embeddings.slice(0, b)),
                                labels, batch.weights);
    }
    result.loss.backward();
    return result;
  };
  StepTotals absolute, relative;
  int done = 0;
  try {
    std::vector<nn::LossAndAccuracy> results(2 * members);
    for (; done < updates; ++done) {
      if (should_stop && should_stop()) break;
      AR3L_RETURN_IF_ERROR(draw_minibatches());
      state_->absolute_optimizer.zero_grad();
      state_->relative_optimizer.zero_grad();
      RunTasks(pool, 2 * members, [&](int task) { results[task] = member_step(task); });
      state_->absolute_optimizer.step();
      state_->relative_optimizer.step();
      for (int m = 0; m < members; ++m) {
        absolute.Add(results[m]);
        relative.Add(results[members + m]);
      }
      if (noise.enabled()) {
        for (int task = 0; task < 2 * members; ++task) {
          noise.Record(task < members ? LabelNoiseFilter::kAbsolute : LabelNoiseFilter::kRelative,
                       task % members, minibatches[task].index,
                       results[task].per_pair.data_ptr<float>());
        }
        noise.Refresh(metrics_.updates + done + 1);
      }
    }
  } catch (const std::exception& e) {
    return InternalError(std::string("train: ") + e.what());
  }
  if (done == 0) return metrics_;
  const double member_steps = double(done) * c.ensemble_size;
  metrics_.updates += done;
  metrics_.labels_used = labels_.size();
  metrics_.absolute_loss = absolute.loss / member_steps;
  metrics_.absolute_accuracy = absolute.counted ? double(absolute.correct) / absolute.counted : 0;
  metrics_.relative_loss = relative.loss / member_steps;
  metrics_.relative_accuracy = relative.counted ? double(relative.correct) / relative.counted : 0;
  metrics_.noise_flagged_absolute = noise.flagged_count(LabelNoiseFilter::kAbsolute);
  metrics_.noise_flagged_relative = noise.flagged_count(LabelNoiseFilter::kRelative);
  return metrics_;
}

bool PreferenceTrainer::noise_flagged(size_t pair, bool absolute) const {
  const LabelNoiseFilter& noise = state_->noise;
  if (!noise.enabled() || pair >= noise.pairs()) return false;
  return noise.flagged(absolute ? LabelNoiseFilter::kAbsolute : LabelNoiseFilter::kRelative, pair);
}

std::unique_ptr<RewardModels> PreferenceTrainer::Snapshot() {
  auto nets = std::make_unique<nn::ModelSet>(config());
  nn::CopyState(*state_->nets.absolute, *nets->absolute);
  nn::CopyState(*state_->nets.relative, *nets->relative);
  return std::unique_ptr<RewardModels>(new RewardModels(std::move(nets), ++version_, metrics_));
}

}  // namespace ar3l::reward

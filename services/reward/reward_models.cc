#include "services/reward/reward_models.h"

#include <ATen/Parallel.h>
#include <c10/core/InferenceMode.h>
#include <dlfcn.h>
#include <malloc.h>
#include <torch/serialize/archive.h>

#include <algorithm>
#include <sstream>
#include <string_view>
#include <thread>

#include "services/reward/checkpoint_envelope.h"
#include "services/reward/checkpoint_archive.h"
#include "services/reward/compute_pool.h"
#include "services/reward/nn/model_set.h"
#include "services/reward/torch_errors.h"

namespace ar3l::reward {
namespace {

constexpr int kEvaluateChunk = 256;

// Member seeds differ per ensemble and per member, all derived from one session seed.
uint64_t MemberSeed(uint64_t seed, int ensemble, int member) {
  return seed * 1000003ULL + static_cast<uint64_t>(ensemble) * 1009ULL + member + 1;
}

torch::Tensor FramesTensor(const float* frames, int count, const ModelConfig& c) {
  return torch::from_blob(const_cast<float*>(frames), {count, 3, c.input_height, c.input_width},
                          torch::kFloat32);
}

// A Linear layer over [N, in] in calls of exactly kRows rows (the last one zero-padded), so a
// frame's output does not depend on how many frames share its pass: one GEMM shape, one
// kernel. At the full batch size the embedding GEMM picked other kernels for other N and a
// relabelled frame's embedding differed from the live one in the last bits (up to 6e-8 in
// P(better), tests/engine/relabeler_test.cc). The packed convolutions are batch-independent
// already (same bits at every N measured).
torch::Tensor BatchInvariantLinear(const torch::nn::Linear& layer, const torch::Tensor& x) {
  constexpr int64_t kRows = 16;
  const int64_t n = x.size(0);
  std::vector<torch::Tensor> parts;
  for (int64_t begin = 0; begin < n; begin += kRows) {
    const int64_t rows = std::min(kRows, n - begin);
    torch::Tensor chunk = x.slice(0, begin, begin + rows);
    if (rows < kRows)
      chunk = torch::cat({chunk, torch::zeros({kRows - rows, x.size(1)}, x.options())});
    // W x^T, not x W^T: BLAS then has the 16 frames along M, one vector block whose lanes do
    // the same arithmetic, where along N they fell into register blocks of different kernels
    // (rows 6-15 of a chunk differed from rows 0-5 in the last bits, measured).
    parts.push_back((torch::mm(layer->weight, chunk.t()).t() + layer->bias).slice(0, 0, rows));
  }
  return torch::cat(parts);
}

// Every parameter and buffer: shape and dtype, parameters first.
using StateLayout = std::vector<std::pair<std::vector<int64_t>, torch::Dtype>>;

StateLayout LayoutOf(const torch::nn::Module& module) {
  StateLayout layout;
  for (const auto& p : module.named_parameters())
    layout.emplace_back(p.value().sizes().vec(), p.value().scalar_type());
  for (const auto& b : module.named_buffers())
    layout.emplace_back(b.value().sizes().vec(), b.value().scalar_type());
  return layout;
}

// The byte size of every tensor a checkpoint of these models holds (Module::save writes every
// parameter and buffer), for CheckpointArchive::CheckTensors.
ArchiveBudget BudgetOf(const nn::ModelSet& nets) {
  ArchiveBudget budget;
  auto add = [&](const torch::nn::Module& module) {
    for (const auto& p : module.named_parameters())
      budget.tensor_bytes.push_back(p.value().numel() * p.value().element_size());
    for (const auto& b : module.named_buffers())
      budget.tensor_bytes.push_back(b.value().numel() * b.value().element_size());
  };
  add(*nets.absolute);
  add(*nets.relative);
  return budget;
}

// Module::load takes whatever tensors the archive holds; a checkpoint must not change shapes,
// dtypes or layouts (the packed encoders read raw, dense memory), nor smuggle in non-finite
// weights.
Status CheckLoadedState(const torch::nn::Module& module, const StateLayout& expected,
                        const std::string& what) {
  if (LayoutOf(module) != expected) {
    return InvalidArgumentError("checkpoint: " + what +
                                " tensors do not have the shapes its config implies");
  }
  for (const auto& tensors : {module.named_parameters(), module.named_buffers()}) {
    for (const auto& t : tensors) {
      if (!t.value().is_contiguous() || t.value().storage_offset() != 0)
        return InvalidArgumentError("checkpoint: " + what + " tensor " + t.key() + " is not dense");
    }
  }
  for (const auto& p : module.named_parameters()) {
    if (p.value().scalar_type() != torch::kFloat32) {
      return InvalidArgumentError("checkpoint: " + what + " parameter " + p.key() +
                                  " is not float32");
    }
    if (!torch::isfinite(p.value()).all().item<bool>()) {
      return InvalidArgumentError("checkpoint: " + what + " parameter " + p.key() +
                                  " is not finite");
    }
  }
  return Status::Ok();
}

Status LoadModule(torch::serialize::InputArchive& archive, const std::string& key,
                  torch::nn::Module& module) {
  const StateLayout expected = LayoutOf(module);
  torch::serialize::InputArchive sub;
  if (!archive.try_read(key, sub))
    return InvalidArgumentError("checkpoint: no '" + key + "' models");
  module.load(sub);
  return CheckLoadedState(module, expected, key);
}

std::string ReadString(torch::serialize::InputArchive& archive, const std::string& key) {
  c10::IValue value;
  archive.read(key, value);
  return value.toStringRef();
}

double ReadDouble(torch::serialize::InputArchive& archive, const std::string& key) {
  c10::IValue value;
  archive.read(key, value);
  return value.toDouble();
}

int64_t ReadInt(torch::serialize::InputArchive& archive, const std::string& key) {
  c10::IValue value;
  archive.read(key, value);
  return value.toInt();
}

}  // namespace

namespace nn {

ModelSet::ModelSet(const ModelConfig& model_config)
    : config(model_config), absolute(model_config), relative(model_config) {
  for (size_t i = 0; i < absolute->size(); ++i) {
    ResetParameters(*absolute->member(i), MemberSeed(config.seed, 0, static_cast<int>(i)));
  }
  for (size_t i = 0; i < relative->size(); ++i) {
    ResetParameters(*relative->member(i), MemberSeed(config.seed, 1, static_cast<int>(i)));
  }
}

void ModelSet::SetTraining(bool training) {
  absolute->train(training);
  relative->train(training);
}

// Pre-packed copies of every member's CNN encoder, built once per immutable snapshot (when the
// trainer publishes it, on the training thread: packing is off the inference path), in the
// config's inference precision where this machine has it, else in fp32.
// fp32: one packed encoder per member, run as a task each. bf16: members fused into one
// network (FusedCnnEncoders: bf16's first layer gains nothing alone), twice: all members of both
// ensembles (`fused`, for passes of 16 frames or more, a task per share of the frames), and
// each ensemble's (`fused_absolute`, `fused_relative`, for smaller passes: a task each, so
// both cores work on a single frame). Interleaved engine_bench runs, frames/s: all six fused
// b1 2.96k / b16 13.1k / b64 14.2k; per ensemble 3.30k / 13.3k / 13.1k.
struct PackedEncoders {
  InferencePrecision precision = InferencePrecision::kFp32;
  std::vector<PackedCnnEncoder> absolute, relative;
  std::unique_ptr<FusedCnnEncoders> fused, fused_absolute, fused_relative;  // bf16

  static std::unique_ptr<PackedEncoders> For(const ModelSet& nets) {
    if (nets.config.backbone != Backbone::kCnn || !PackedCnnEncoder::Supported()) return nullptr;
    auto packed = std::make_unique<PackedEncoders>();
    if (PackedCnnEncoder::Supported(nets.config.inference_precision))
      packed->precision = nets.config.inference_precision;
    if (packed->precision == InferencePrecision::kBf16) {
      std::vector<const CnnEncoderImpl*> absolute, relative;
      for (size_t i = 0; i < nets.absolute->size(); ++i) {
        absolute.push_back(
            &dynamic_cast<const CnnEncoderImpl&>(nets.absolute->member(i)->encoder()));
        relative.push_back(
            &dynamic_cast<const CnnEncoderImpl&>(nets.relative->member(i)->encoder()));
      }
      packed->fused_absolute = std::make_unique<FusedCnnEncoders>(absolute, packed->precision);
      packed->fused_relative = std::make_unique<FusedCnnEncoders>(relative, packed->precision);
      std::vector<const CnnEncoderImpl*> all = absolute;
      all.insert(all.end(), relative.begin(), relative.end());
      packed->fused = std::make_unique<FusedCnnEncoders>(all, packed->precision);
      return packed;
    }
    for (size_t i = 0; i < nets.absolute->size(); ++i) {
      packed->absolute.emplace_back(
          dynamic_cast<const CnnEncoderImpl&>(nets.absolute->member(i)->encoder()),
          packed->precision);
      packed->relative.emplace_back(
          dynamic_cast<const CnnEncoderImpl&>(nets.relative->member(i)->encoder()),
          packed->precision);
    }
    return packed;
  }
};

}  // namespace nn

std::string TrainingMetrics::ToJson() const {
  std::ostringstream out;
  out.precision(9);
  out << "{\"updates\":" << updates << ",\"labels_used\":" << labels_used
      << ",\"absolute_loss\":" << absolute_loss << ",\"absolute_accuracy\":" << absolute_accuracy
      << ",\"relative_loss\":" << relative_loss << ",\"relative_accuracy\":" << relative_accuracy;
  if (audit_pairs != 0) {
    out << ",\"audit_pairs\":" << audit_pairs
        << ",\"audit_absolute_accuracy\":" << audit_absolute_accuracy
        << ",\"audit_relative_accuracy\":" << audit_relative_accuracy;
  }
  if (noise_flagged_absolute != 0 || noise_flagged_relative != 0) {
    out << ",\"noise_flagged_absolute\":" << noise_flagged_absolute
        << ",\"noise_flagged_relative\":" << noise_flagged_relative;
  }
  out << "}";
  return out.str();
}

RewardModels::RewardModels(std::unique_ptr<nn::ModelSet> nets, uint64_t version,
                           TrainingMetrics metrics)
    : nets_(std::move(nets)), version_(version), metrics_(metrics) {
  nets_->SetTraining(false);
  packed_ = nn::PackedEncoders::For(*nets_);
  std::vector<ComparisonHeads::Member> heads;
  auto copy = [](const torch::Tensor& t) {
    const torch::Tensor c = t.detach().contiguous();
    return std::vector<float>(c.data_ptr<float>(), c.data_ptr<float>() + c.numel());
  };
  for (size_t m = 0; m < nets_->relative->size(); ++m) {
    const auto& net = *nets_->relative->member(m);
    heads.push_back({copy(net.hidden_layer()->weight), copy(net.hidden_layer()->bias),
                     copy(net.logits_layer()->weight), copy(net.logits_layer()->bias)});
  }
  heads_ = ComparisonHeads(nets_->config.embedding_dim, nets_->config.head_hidden, heads);
}

RewardModels::~RewardModels() = default;

StatusOr<std::unique_ptr<RewardModels>> RewardModels::Create(const ModelConfig& config) {
  AR3L_RETURN_IF_ERROR(config.Validate());
  try {
    return std::unique_ptr<RewardModels>(
        new RewardModels(std::make_unique<nn::ModelSet>(config), 0, TrainingMetrics{}));
  } catch (const std::exception& e) {
    return InternalError(std::string("creating reward models: ") + e.what());
  }
}

const ModelConfig& RewardModels::config() const { return nets_->config; }

InferencePrecision RewardModels::inference_precision() const {
  return packed_ ? packed_->precision : InferencePrecision::kFp32;
}

bool InferencePrecisionSupported(InferencePrecision precision) {
  return precision == InferencePrecision::kFp32 || nn::PackedCnnEncoder::Supported(precision);
}

int RewardModels::frame_floats() const { return 3 * config().input_height * config().input_width; }

int RewardModels::embedding_width() const {
  return config().ensemble_size * config().embedding_dim;
}

StatusOr<EncodedFrames> RewardModels::Encode(const float* frames, int count,
                                             ComputePool* pool) const {
  StatusOr<std::unique_ptr<EncoderPass>> pass = StartEncode(frames, count, pool);
  if (!pass.ok()) return pass.status();
  (*pass)->Help();
  return (*pass)->Finish();
}

struct EncoderPass::State {
  int count = 0;
  int members = 0;
  int embedding_width = 0;
  // Per member: task m < M: absolute member m's scores [N]; task M + m: relative member m's
  // embeddings [N, E]. Members share nothing, so they run on the pool's cores at once.
  // Fused (bf16): task c runs every member on the c-th share of the frames, or (small passes)
  // task 0 the absolute members and task 1 the relative ones on all frames; chunk_outputs[c *
  // 2M + j] holds output j's rows of share c.
  int tasks = 0;
  std::function<void(int)> task;
  std::vector<torch::Tensor> outputs;             // [2 M], filled by the tasks (or Finish)
  std::vector<torch::Tensor> chunk_outputs;       // fused: [chunks * 2 M]
  std::unique_ptr<ComputePool::Started> started;  // null without a pool
  int next_unpooled = 0;                          // without a pool: Help runs them all
  std::string error;  // a member's exception without a pool (Wait rethrows the pool's)
};

EncoderPass::EncoderPass(std::unique_ptr<State> state) : state_(std::move(state)) {}

EncoderPass::~EncoderPass() = default;  // ~Started waits for the members still running

void EncoderPass::Help() {
  while (HelpOnce()) {
  }
}

bool EncoderPass::HelpOnce() {
  if (state_->started) return state_->started->HelpOnce();
  if (state_->next_unpooled == state_->tasks) return false;
  try {
    state_->task(state_->next_unpooled++);
  } catch (const std::exception& e) {
    state_->error = e.what();
  }
  return true;
}

bool EncoderPass::Finished() const {
  if (state_->started) return state_->started->Finished();
  return state_->next_unpooled == state_->tasks;
}

StatusOr<EncodedFrames> EncoderPass::Finish() {
  State& st = *state_;
  EncodedFrames out;
  out.count = st.count;
  out.embedding_width = st.embedding_width;
  try {
    if (st.started) {
      st.started->Wait();
    } else {
      Help();
    }
    if (!st.error.empty()) return InternalError("encode: " + st.error);
    if (st.count == 0) return out;
    c10::InferenceMode inference;
    if (!st.chunk_outputs.empty()) {
      const int outputs = 2 * st.members;
      const int chunks = static_cast<int>(st.chunk_outputs.size()) / outputs;
      for (int j = 0; j < outputs; ++j) {
        std::vector<torch::Tensor> rows;
        for (int c = 0; c < chunks; ++c) rows.push_back(st.chunk_outputs[c * outputs + j]);
        st.outputs[j] = rows.size() == 1 ? rows[0] : torch::cat(rows);
      }
    }
    torch::Tensor absolute = st.outputs[0].clone();
    for (int m = 1; m < st.members; ++m) absolute += st.outputs[m];
    absolute = (absolute / static_cast<double>(st.members)).contiguous();  // [N]
    const torch::Tensor spread =
        torch::stack(
            std::vector<torch::Tensor>(st.outputs.begin(), st.outputs.begin() + st.members))
            .std({0}, /*unbiased=*/false)
            .contiguous();  // [N]
    const torch::Tensor embeddings =
        torch::stack(std::vector<torch::Tensor>(st.outputs.begin() + st.members, st.outputs.end()),
                     1)
            .contiguous();  // [N, M, E]
    out.absolute.assign(absolute.data_ptr<float>(), absolute.data_ptr<float>() + st.count);
    out.absolute_std.assign(spread.data_ptr<float>(), spread.data_ptr<float>() + st.count);
    const torch::Tensor members =
        torch::stack(
            std::vector<torch::Tensor>(st.outputs.begin(), st.outputs.begin() + st.members), 1)
            .contiguous();  // [N, M]
    out.absolute_members.assign(members.data_ptr<float>(),
                                members.data_ptr<float>() + members.numel());
    out.embeddings.assign(embeddings.data_ptr<float>(),
                          embeddings.data_ptr<float>() + embeddings.numel());
  } catch (const std::exception& e) {
    return InternalError(std::string("encode: ") + e.what());
  }
  return out;
}

StatusOr<std::unique_ptr<EncoderPass>> RewardModels::StartEncode(
    const float* frames, int count, ComputePool* pool, ComputePool::Priority priority) const {
  if (count < 0 || (count > 0 && frames == nullptr)) {
    return InvalidArgumentError("encode: no frames given");
  }
  auto state = std::make_unique<EncoderPass::State>();
  state->count = count;
  state->embedding_width = embedding_width();
  if (count == 0) return std::unique_ptr<EncoderPass>(new EncoderPass(std::move(state)));
  state->members = config().ensemble_size;
  state->outputs.resize(2 * state->members);
  torch::Tensor images, packed_images;
  try {
    c10::InferenceMode inference;
    images = FramesTensor(frames, count, config());
    if (packed_ && !packed_->fused)
      packed_images = nn::PackedCnnEncoder::ToPacked(images, packed_->precision);
  } catch (const std::exception& e) {
    return InternalError(std::string("encode: ") + e.what());
  }
  const int members = state->members;
  if (packed_ && packed_->fused) {
    // Fused. Passes of 16 frames or more: every member in one network, a task per pool thread
    // and share of the frames (at least 8 each). Smaller passes on a pool: a task per ensemble.
    constexpr int kMinFusedRows = 8;
    const int threads = pool != nullptr ? pool->threads() : 1;
    const bool per_ensemble = threads > 1 && count < 2 * kMinFusedRows;
    const int chunks = per_ensemble ? 1 : std::max(1, std::min(threads, count / kMinFusedRows));
    state->tasks = per_ensemble ? 2 : chunks;
    state->chunk_outputs.resize(size_t(chunks) * 2 * members);
    std::vector<torch::Tensor>* chunk_outputs = &state->chunk_outputs;
    state->task = [this, members, chunks, per_ensemble, count, chunk_outputs, images](int task) {
      c10::InferenceMode member_inference;
      const int chunk = per_ensemble ? 0 : task;
      const int64_t begin = int64_t(count) * chunk / chunks,
                    end = int64_t(count) * (chunk + 1) / chunks;
      // Which members this task runs, and where the first of them is in `fused`'s output.
      const nn::FusedCnnEncoders& fused =
          !per_ensemble ? *packed_->fused
                        : (task == 0 ? *packed_->fused_absolute : *packed_->fused_relative);
      const bool absolute = !per_ensemble || task == 0, relative = !per_ensemble || task == 1;
      const int relative_offset = per_ensemble ? 0 : members;
      const torch::Tensor features = fused.forward(nn::PackedCnnEncoder::ToPacked(
          images.slice(0, begin, end), packed_->precision));  // [n, members run * 128, h, w]
      torch::Tensor* out = chunk_outputs->data() + size_t(chunk) * 2 * members;
      for (int m = 0; m < members; ++m) {
        if (absolute) {
          out[m] = torch::tanh(BatchInvariantLinear(nets_->absolute->member(m)->head_layer(),
                                                    fused.MemberFeatures(features, m)))
                       .squeeze(1);
        }
        if (relative) {
          out[members + m] = torch::tanh(
              BatchInvariantLinear(nets_->relative->member(m)->embedding_layer(),
                                   fused.MemberFeatures(features, relative_offset + m)));
        }
      }
    };
  } else {
    state->tasks = 2 * members;
    std::vector<torch::Tensor>* outputs = &state->outputs;
    state->task = [this, members, outputs, images, packed_images](int task) {
      c10::InferenceMode member_inference;  // thread-local: each worker sets its own
      const int m = task % members;
      if (task < members) {
        auto net = nets_->absolute->member(m);
        (*outputs)[task] =
            packed_ ? torch::tanh(BatchInvariantLinear(net->head_layer(),
                                                       packed_->absolute[m].forward(packed_images)))
                          .squeeze(1)
                    : net->forward(images);
      } else {
        auto net = nets_->relative->member(m);
        (*outputs)[task] =
            packed_ ? torch::tanh(BatchInvariantLinear(net->embedding_layer(),
                                                       packed_->relative[m].forward(packed_images)))
                    : net->embed(images);
      }
    };
  }
  if (pool != nullptr && pool->threads() > 1 && state->tasks > 1)
    state->started = pool->Start(state->tasks, state->task, priority);
  return std::unique_ptr<EncoderPass>(new EncoderPass(std::move(state)));
}

StatusOr<std::vector<Comparison>> RewardModels::Compare(const float* earlier, const float* later,
                                                        int count) const {
  if (count < 0 || (count > 0 && (earlier == nullptr || later == nullptr))) {
    return InvalidArgumentError("compare: no embeddings given");
  }
  std::vector<Comparison> out(count);
  if (count == 0) return out;
  try {
    heads_.Compare(earlier, later, count, out.data());
  } catch (const std::exception& e) {
    return InternalError(std::string("compare: ") + e.what());
  }
  return out;
}

StatusOr<PairAccuracy> RewardModels::Evaluate(const float* first, const float* second,
                                              const int* labels, int count) const {
  if (count <= 0 || first == nullptr || second == nullptr || labels == nullptr) {
    return InvalidArgumentError("evaluate: no pairs given");
  }
  PairAccuracy out;
  int64_t absolute_correct = 0, relative_correct = 0;
  try {
    c10::InferenceMode inference;
    for (int start = 0; start < count; start += kEvaluateChunk) {
      const int n = std::min(kEvaluateChunk, count - start);
      const size_t offset = size_t(start) * frame_floats();
      const torch::Tensor x1 = FramesTensor(first + offset, n, config());
      const torch::Tensor x2 = FramesTensor(second + offset, n, config());
      const torch::Tensor y =
          torch::from_blob(const_cast<int*>(labels + start), {n}, torch::kInt32).to(torch::kLong);
      const auto absolute =
          nn::BradleyTerryLoss(nets_->absolute->forward(x1), nets_->absolute->forward(x2), y);
      const auto relative = nn::RelativeLoss(
          nets_->relative->compare(nets_->relative->embed(x1), nets_->relative->embed(x2)), y);
      absolute_correct += absolute.correct;
      out.absolute_pairs += absolute.counted;
      relative_correct += relative.correct;
      out.relative_pairs += relative.counted;
    }
  } catch (const std::exception& e) {
    return InternalError(std::string("evaluate: ") + e.what());
  }
  if (out.absolute_pairs > 0) out.absolute = double(absolute_correct) / out.absolute_pairs;
  out.relative = double(relative_correct) / out.relative_pairs;
  return out;
}

void RewardModels::RecordAudit(const PairAccuracy& audit) {
  metrics_.audit_pairs = static_cast<uint64_t>(audit.relative_pairs);
  metrics_.audit_absolute_accuracy = audit.absolute;
  metrics_.audit_relative_accuracy = audit.relative;
}

StatusOr<std::string> RewardModels::Serialize() const {
  try {
    torch::serialize::OutputArchive archive;
    archive.write("config", c10::IValue(config().ToText()));
    archive.write("version", c10::IValue(static_cast<int64_t>(version_)));
    archive.write("metrics.updates", c10::IValue(static_cast<int64_t>(metrics_.updates)));
    archive.write("metrics.labels_used", c10::IValue(static_cast<int64_t>(metrics_.labels_used)));
    archive.write("metrics.absolute_loss", c10::IValue(metrics_.absolute_loss));
    archive.write("metrics.absolute_accuracy", c10::IValue(metrics_.absolute_accuracy));
    archive.write("metrics.relative_loss", c10::IValue(metrics_.relative_loss));
    archive.write("metrics.relative_accuracy", c10::IValue(metrics_.relative_accuracy));
    torch::serialize::OutputArchive absolute, relative;
    nets_->absolute->save(absolute);
    nets_->relative->save(relative);
    archive.write("absolute", absolute);
    archive.write("relative", relative);
    std::ostringstream payload_stream;
    archive.save_to(payload_stream);
    return WrapCheckpoint(payload_stream.str());
  } catch (const std::exception& e) {
    return InternalError("serialize checkpoint: " + ExceptionLine(e));
  }
}

StatusOr<std::unique_ptr<RewardModels>> RewardModels::Deserialize(const std::string& bytes,
                                                                  const ModelConfig* expected) {
  auto payload = UnwrapCheckpoint(bytes);
  if (!payload.ok()) return payload.status();
  // Nothing the archive declares is allocated before it is checked against the models it must
  // load into: those of the session's config, or of the archive's own without one.
  auto inspected = CheckpointArchive::Inspect(*payload);
  if (!inspected.ok()) return inspected.status();
  auto config = ModelConfig::FromText(inspected->config_text());
  if (!config.ok()) return InvalidArgumentError("checkpoint: " + config.status().message());
  if (expected != nullptr) {
    const std::string mismatch = expected->ArchitectureMismatch(*config, "checkpoint", "session");
    if (!mismatch.empty()) {
      return InvalidArgumentError("checkpoint does not match the session's models: " + mismatch);
    }
  }
  ModelConfig model_config = *config;
  if (expected != nullptr) {  // training settings follow the session, not the file
    model_config.learning_rate = expected->learning_rate;
    model_config.batch_size = expected->batch_size;
    model_config.seed = expected->seed;
    model_config.inference_precision = expected->inference_precision;
  }
  try {
    auto nets = std::make_unique<nn::ModelSet>(model_config);
    AR3L_RETURN_IF_ERROR(inspected->CheckTensors(BudgetOf(*nets)));
    torch::serialize::InputArchive archive;
    archive.load_from(payload->data(), payload->size());
    if (ReadString(archive, "config") != inspected->config_text()) {
      return InvalidArgumentError("checkpoint: data.pkl's config reads differently in LibTorch");
    }
    const int64_t version = ReadInt(archive, "version");
    TrainingMetrics metrics;
    metrics.updates = static_cast<uint64_t>(ReadInt(archive, "metrics.updates"));
    metrics.labels_used = static_cast<uint64_t>(ReadInt(archive, "metrics.labels_used"));
    metrics.absolute_loss = ReadDouble(archive, "metrics.absolute_loss");
    metrics.absolute_accuracy = ReadDouble(archive, "metrics.absolute_accuracy");
    metrics.relative_loss = ReadDouble(archive, "metrics.relative_loss");
    metrics.relative_accuracy = ReadDouble(archive, "metrics.relative_accuracy");
    if (version < 0) return InvalidArgumentError("checkpoint: negative version");
    AR3L_RETURN_IF_ERROR(LoadModule(archive, "absolute", *nets->absolute));
    AR3L_RETURN_IF_ERROR(LoadModule(archive, "relative", *nets->relative));
    return std::unique_ptr<RewardModels>(
        new RewardModels(std::move(nets), static_cast<uint64_t>(version), metrics));
  } catch (const std::exception& e) {
    return InvalidArgumentError("checkpoint: unreadable: " + ExceptionLine(e));
  }
}

std::unique_ptr<RewardModels> RewardModels::Clone() const {
  auto nets = std::make_unique<nn::ModelSet>(config());
  nn::CopyState(*nets_->absolute, *nets->absolute);
  nn::CopyState(*nets_->relative, *nets->relative);
  return std::unique_ptr<RewardModels>(new RewardModels(std::move(nets), version_, metrics_));
}

void ConfigureComputeThreads(int intra_op_threads, int blas_threads) {
  // OpenBLAS is loaded by LibTorch; when present, its pool must not compete with LibTorch's.
  using SetThreads = void (*)(int);
  for (const char* name : {"openblas_set_num_threads", "goto_set_num_threads"}) {
    if (auto fn = reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, name))) {
      fn(std::max(1, blas_threads));
      break;
    }
  }
  at::set_num_threads(std::max(1, intra_op_threads));
  // Activations of a batch are MiBs; glibc's defaults can mmap and unmap them on every call,
  // a page-fault storm measured here at up to 10x slower. Keep them in the heap instead.
  mallopt(M_MMAP_THRESHOLD, 64 << 20);
  mallopt(M_TRIM_THRESHOLD, 256 << 20);
  // Those kept buffers are per malloc arena, and glibc makes up to 8 per core, each keeping
  // its own peak of activations. After the 100k-step service benchmark on 2 cores: default
  // arenas 444-465 MiB RSS, 4 arenas 363-367 MiB at the same frames/s, 2 arenas 353-358 MiB
  // but 17% fewer frames/s (malloc lock contention). Two per core, then.
  mallopt(M_ARENA_MAX, 2 * std::max(1, static_cast<int>(std::thread::hardware_concurrency())));
}

}  // namespace ar3l::reward

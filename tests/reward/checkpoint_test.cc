// Checkpoints: exact round trips, config checks, and a table of bad inputs that must be
// rejected with INVALID_ARGUMENT (never a crash).
#include <gtest/gtest.h>
#include <torch/serialize/archive.h>

#include <cstring>
#include <random>
#include <sstream>

#include "services/reward/nn/model_set.h"
#include "services/reward/reward_models.h"
#include "services/reward/trainer.h"
#include "tests/support/synthetic_frames.h"

namespace ar3l::reward {
namespace {

using ar3l::testing::RandomFrames;

// A trained (non-initial) snapshot, so the round trip carries real weights and metrics.
std::unique_ptr<RewardModels> TrainedModels(const ModelConfig& config) {
  auto trainer = PreferenceTrainer::Create(config);
  EXPECT_TRUE(trainer.ok());
  const int n = (*trainer)->frame_floats();
  const auto frames = RandomFrames(8, n, 3);
  for (int i = 0; i < 4; ++i) {
    EXPECT_TRUE((*trainer)->AddPair(&frames[2 * i * n], &frames[(2 * i + 1) * n], i % 3 - 1).ok());
  }
  EXPECT_TRUE((*trainer)->Train(3).ok());
  return (*trainer)->Snapshot();
}

void ExpectIdenticalPredictions(const RewardModels& a, const RewardModels& b) {
  const auto frames = RandomFrames(5, a.frame_floats(), 4);
  auto ea = a.Encode(frames.data(), 5), eb = b.Encode(frames.data(), 5);
  ASSERT_TRUE(ea.ok() && eb.ok());
  EXPECT_EQ(0, std::memcmp(ea->absolute.data(), eb->absolute.data(), 5 * sizeof(float)));
  EXPECT_EQ(0, std::memcmp(ea->embeddings.data(), eb->embeddings.data(),
                           ea->embeddings.size() * sizeof(float)));
  auto ca = a.Compare(ea->embedding(0), ea->embedding(1), 1);
  auto cb = b.Compare(eb->embedding(0), eb->embedding(1), 1);
  ASSERT_TRUE(ca.ok() && cb.ok());
  EXPECT_EQ((*ca)[0].forward.better, (*cb)[0].forward.better);
  EXPECT_EQ((*ca)[0].backward.better, (*cb)[0].backward.better);
}

TEST(CheckpointTest, RoundTripGivesBitIdenticalPredictions) {
  ModelConfig config;
  config.seed = 5;
  auto models = TrainedModels(config);
  auto bytes = models->Serialize();
  ASSERT_TRUE(bytes.ok()) << bytes.status().ToString();
  auto restored = RewardModels::Deserialize(*bytes, &config);
  ASSERT_TRUE(restored.ok()) << restored.status().ToString();
  EXPECT_EQ((*restored)->version(), models->version());
  EXPECT_EQ((*restored)->metrics().updates, 3u);
  EXPECT_EQ((*restored)->metrics().ToJson(), models->metrics().ToJson());
  EXPECT_EQ((*restored)->config().ToText(), config.ToText());
  ExpectIdenticalPredictions(*models, **restored);
  ExpectIdenticalPredictions(*models, *models->Clone());
}

TEST(CheckpointTest, ResNetRoundTripKeepsBatchNormState) {
  ModelConfig config;
  config.backbone = Backbone::kResNet18;
  config.input_width = config.input_height = 48;
  config.ensemble_size = 1;
  config.batch_size = 4;
  auto models = TrainedModels(config);  // training moves the BatchNorm running statistics
  auto bytes = models->Serialize();
  ASSERT_TRUE(bytes.ok());
  auto restored = RewardModels::Deserialize(*bytes, nullptr);
  ASSERT_TRUE(restored.ok()) << restored.status().ToString();
  EXPECT_EQ((*restored)->config().backbone, Backbone::kResNet18);
  ExpectIdenticalPredictions(*models, **restored);
}

TEST(CheckpointTest, TrainingResumesFromARestoredCheckpoint) {
  auto models = TrainedModels(ModelConfig{});
  auto restored = RewardModels::Deserialize(*models->Serialize(), nullptr);
  ASSERT_TRUE(restored.ok());
  auto trainer = PreferenceTrainer::FromModels(**restored);
  ASSERT_TRUE(trainer.ok());
  auto snapshot = (*trainer)->Snapshot();
  EXPECT_EQ(snapshot->version(), models->version() + 1);
  ExpectIdenticalPredictions(*models, *snapshot);
}

TEST(CheckpointTest, ConfigMismatchIsAClearError) {
  auto bytes = TrainedModels(ModelConfig{})->Serialize();
  ASSERT_TRUE(bytes.ok());
  const std::vector<std::pair<std::string, void (*)(ModelConfig&)>> cases = {
      {"ensemble_size", [](ModelConfig& c) { c.ensemble_size = 5; }},
      {"input_width", [](ModelConfig& c) { c.input_width = 96; }},
      {"backbone", [](ModelConfig& c) { c.backbone = Backbone::kResNet18; }},
      {"embedding_dim", [](ModelConfig& c) { c.embedding_dim = 64; }},
  };
  for (const auto& [field, mutate] : cases) {
    ModelConfig expected;
    mutate(expected);
    auto result = RewardModels::Deserialize(*bytes, &expected);
    EXPECT_EQ(result.status().code(), StatusCode::kInvalidArgument) << field;
    EXPECT_NE(result.status().message().find(field), std::string::npos)
        << result.status().message();
  }
  ModelConfig five_members;  // the wording the proto documents
  five_members.ensemble_size = 5;
  EXPECT_EQ(RewardModels::Deserialize(*bytes, &five_members).status().message(),
            "checkpoint does not match the session's models: ensemble_size: checkpoint 3, "
            "session 5");
  ModelConfig other_training;  // training settings may differ: they follow the session
  other_training.learning_rate = 1e-3;
  EXPECT_TRUE(RewardModels::Deserialize(*bytes, &other_training).ok());
}

uint64_t Fnv1a64(const std::string& s) {
  uint64_t hash = 1469598103934665603ULL;
  for (unsigned char c : s) hash = (hash ^ c) * 1099511628211ULL;
  return hash;
}

// An envelope with a valid header and checksum around any payload: reaches the parser.
std::string Envelope(const std::string& payload) {
  std::string bytes = "AR3LCKP1";
  const uint64_t size = payload.size(), hash = Fnv1a64(payload);
  bytes.append(reinterpret_cast<const char*>(&size), 8);
  bytes.append(reinterpret_cast<const char*>(&hash), 8);
  return bytes + payload;
}

// A torch archive like a real checkpoint, with the relative ensemble taken from `relative`.
std::string CraftedArchive(const std::string& config_text, const nn::ModelSet& nets,
                           bool with_relative) {
  torch::serialize::OutputArchive archive;
  archive.write("config", c10::IValue(config_text));
  archive.write("version", c10::IValue(int64_t{1}));
  for (const char* key : {"metrics.updates", "metrics.labels_used"}) {
    archive.write(key, c10::IValue(int64_t{0}));
  }
  for (const char* key : {"metrics.absolute_loss", "metrics.absolute_accuracy",
                          "metrics.relative_loss", "metrics.relative_accuracy"}) {
    archive.write(key, c10::IValue(0.0));
  }
  torch::serialize::OutputArchive absolute, relative;
  nets.absolute->save(absolute);
  archive.write("absolute", absolute);
  if (with_relative) {
    nets.relative->save(relative);
    archive.write("relative", relative);
  }
  std::ostringstream out;
  archive.save_to(out);
  return out.str();
}

TEST(CheckpointTest, BadInputsAreRejected) {
  auto good = TrainedModels(ModelConfig{})->Serialize();
  ASSERT_TRUE(good.ok());
  ModelConfig narrow;
  narrow.embedding_dim = 64;
  nn::ModelSet narrow_nets(narrow);
  nn::ModelSet default_nets{ModelConfig{}};
  std::string flipped = *good;
  flipped[flipped.size() / 2] ^= 0x40;

  const std::vector<std::pair<std::string, std::string>> cases = {
      {"empty", ""},
      {"not a checkpoint", "hello, world"},
      {"magic only", "AR3LCKP1"},
      {"truncated by one byte", good->substr(0, good->size() - 1)},
      {"truncated to half", good->substr(0, good->size() / 2)},
      {"one flipped bit", flipped},
      {"garbage payload", Envelope(std::string(4096, '\x5a'))},
      {"bad config text", Envelope(CraftedArchive("backbone=vgg", default_nets, true))},
      {"missing relative ensemble",
       Envelope(CraftedArchive(ModelConfig{}.ToText(), default_nets, false))},
      {"tensor shapes that lie",
       Envelope(CraftedArchive(ModelConfig{}.ToText(), narrow_nets, true))},
  };
  for (const auto& [name, bytes] : cases) {
    auto result = RewardModels::Deserialize(bytes, nullptr);
    EXPECT_EQ(result.status().code(), StatusCode::kInvalidArgument) << name;
    EXPECT_NE(result.status().message().find("checkpoint"), std::string::npos)
        << name << ": " << result.status().message();
  }
}

}  // namespace
}  // namespace ar3l::reward

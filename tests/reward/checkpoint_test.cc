// Checkpoints: exact round trips, config checks, a table of bad inputs that must be rejected
// with INVALID_ARGUMENT and a one-line message (never a crash), and crafted archives that must be
// refused before LibTorch allocates what they declare or runs what they define.
#include <gtest/gtest.h>
#include <torch/serialize/archive.h>

#include <algorithm>
#include <cstring>
#include <random>
#include <sstream>

#include "services/reward/nn/model_set.h"
#include "services/reward/reward_models.h"
#include "services/reward/trainer.h"
#include "tests/support/crafted_checkpoints.h"
#include "tests/support/peak_memory.h"
#include "tests/support/synthetic_frames.h"

namespace ar3l::reward {
namespace {

using ar3l::testing::RandomFrames;
using ar3l::testing::ZipRecord;

// One line that names the problem: no LibTorch backtrace, no TorchScript excerpt.
void ExpectOneLine(const Status& status, const std::string& name) {
  const std::string& message = status.message();
  EXPECT_EQ(message.find('\n'), std::string::npos) << name << ": " << message;
  EXPECT_EQ(message.find("frame #"), std::string::npos) << name << ": " << message;
  EXPECT_EQ(message.find("Exception raised from"), std::string::npos) << name << ": " << message;
}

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
  // Against the session's config too: the int64 BatchNorm counters are in the budget.
  auto into_session = RewardModels::Deserialize(*bytes, &config);
  ASSERT_TRUE(into_session.ok()) << into_session.status().ToString();
  ExpectIdenticalPredictions(*models, **into_session);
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
      {"archive cut in half", Envelope(good->substr(24, (good->size() - 24) / 2))},
      {"archive cut before its end record", Envelope(good->substr(24, good->size() - 24 - 10))},
  };
  for (const auto& [name, bytes] : cases) {
    for (const ModelConfig* expected :
         std::vector<const ModelConfig*>{nullptr, &default_nets.config}) {
      auto result = RewardModels::Deserialize(bytes, expected);
      EXPECT_EQ(result.status().code(), StatusCode::kInvalidArgument) << name;
      EXPECT_NE(result.status().message().find("checkpoint"), std::string::npos)
          << name << ": " << result.status().message();
      ExpectOneLine(result.status(), name);
    }
  }
}

// ---- crafted archives ---------------------------------------------------------------------

// Deserialize into the session's models, and how much it raised this process's peak resident
// memory.
struct Measured {
  Status status;
  int64_t peak_growth = 0;
};
Measured DeserializeMeasured(const std::string& bytes, const ModelConfig* expected) {
  EXPECT_TRUE(ar3l::testing::ResetPeakResident()) << "cannot reset the peak RSS here";
  const int64_t before = ar3l::testing::PeakResidentBytes();
  auto result = RewardModels::Deserialize(bytes, expected);
  return {result.status(), ar3l::testing::PeakResidentBytes() - before};
}

constexpr int64_t kMiB = 1 << 20;

class CraftedCheckpointTest : public ::testing::Test {
 protected:
  void SetUp() override {
    auto bytes = TrainedModels(config_)->Serialize();
    ASSERT_TRUE(bytes.ok());
    good_ = *bytes;
    records_ = ar3l::testing::ReadZip(ar3l::testing::CheckpointPayload(good_));
    ASSERT_FALSE(records_.empty());
  }
  std::string Rebuilt() const {
    return ar3l::testing::WrapCheckpoint(ar3l::testing::WriteZip(records_));
  }
  ZipRecord& Record(const std::string& name) {
    ZipRecord* r = ar3l::testing::FindRecord(records_, name);
    EXPECT_NE(r, nullptr) << name;
    static ZipRecord none;
    return r != nullptr ? *r : none;
  }
  // The code/ file of the first class with a weight and a bias (a conv layer), and its
  // qualifier, e.g. "__torch__.___torch_mangle_4".
  std::pair<ZipRecord*, std::string> LayerClass() {
    for (ZipRecord& r : records_) {
      if (r.name.size() > 3 && r.name.compare(r.name.size() - 3, 3, ".py") == 0 &&
          r.data.find("weight : Tensor") != std::string::npos &&
          r.data.find("bias : Tensor") != std::string::npos) {
        std::string qualifier = r.name.substr(r.name.find("code/") + 5);
        qualifier = qualifier.substr(0, qualifier.size() - 3);
        for (char& c : qualifier) c = c == '/' ? '.' : c;
        return {&r, qualifier};
      }
    }
    return {nullptr, ""};
  }

  ModelConfig config_;  // the default models: 72 tensors, the largest 294912 bytes
  std::string good_;
  std::vector<ZipRecord> records_;
};

TEST_F(CraftedCheckpointTest, ARewrittenArchiveStillLoads) {
  auto restored = RewardModels::Deserialize(Rebuilt(), &config_);  // every record now stored
  ASSERT_TRUE(restored.ok()) << restored.status().ToString();
  auto original = RewardModels::Deserialize(good_, &config_);
  ASSERT_TRUE(original.ok()) << original.status().ToString();
  ExpectIdenticalPredictions(**original, **restored);
}

// A 1 MiB deflated record that declares 1 GiB: LibTorch allocated and inflated all of it (peak
// RSS +1 GiB), then loaded the checkpoint, since the tensor only views its first 256 KiB.
TEST_F(CraftedCheckpointTest, AHugeDeclaredRecordIsRefusedBeforeAllocating) {
  Record("archive/data/38") = ar3l::testing::DeflatedZeros("archive/data/38", 1024 * kMiB);
  const std::string compressed_size = std::to_string(Record("archive/data/38").data.size());
  const std::string bomb = Rebuilt();
  ASSERT_LT(bomb.size(), good_.size() + 2 * kMiB);
  for (const ModelConfig* expected : std::vector<const ModelConfig*>{&config_, nullptr}) {
    const Measured loaded = DeserializeMeasured(bomb, expected);
    EXPECT_EQ(loaded.status.code(), StatusCode::kInvalidArgument) << loaded.status.ToString();
    EXPECT_EQ(loaded.status.message(),
              "checkpoint: record 'data/38' declares 1073741824 bytes compressed to " +
                  compressed_size + "; tensor records are stored uncompressed")
        << loaded.status.message();
    ExpectOneLine(loaded.status, "bomb");
    EXPECT_LT(loaded.peak_growth, 100 * kMiB);
  }
}

// Tensor records that data.pkl describes consistently, but that the session's models do not
// have: one 16x their largest tensor (LibTorch read all 4.5 MiB and loaded the checkpoint, the
// weight viewing the first 4800 bytes), and one of a size none of them has.
TEST_F(CraftedCheckpointTest, ARecordLargerThanTheModelsTensorsIsRefused) {
  const std::string pickle = Record("archive/data.pkl").data;
  Record("archive/data.pkl") = ar3l::testing::StoredRecord(
      "archive/data.pkl", ar3l::testing::EditFirstStorage(pickle, "", 16 * 294912 / 4));
  Record("archive/data/0") =
      ar3l::testing::StoredRecord("archive/data/0", std::string(16 * 294912, '\0'));
  for (const ModelConfig* expected : std::vector<const ModelConfig*>{&config_, nullptr}) {
    const Status status = RewardModels::Deserialize(Rebuilt(), expected).status();
    EXPECT_EQ(status.ToString(),
              "INVALID_ARGUMENT: checkpoint: record 'data/0' declares 4718592 bytes; the model "
              "needs at most 294912 per tensor");
  }
  Record("archive/data.pkl") = ar3l::testing::StoredRecord(
      "archive/data.pkl", ar3l::testing::EditFirstStorage(pickle, "", 3));
  Record("archive/data/0") = ar3l::testing::StoredRecord("archive/data/0", std::string(12, '\0'));
  const Status status = RewardModels::Deserialize(Rebuilt(), &config_).status();
  EXPECT_EQ(status.ToString(),
            "INVALID_ARGUMENT: checkpoint: record 'data/0' holds 12 bytes, the size of no further "
            "tensor of the model");
}

// The first storage (conv1's weight, 1200 floats in 'data/0') pointed at 'data/1' (its bias,
// 64 bytes): LibTorch made a 4800-byte tensor over the 64-byte buffer and read past its end.
// Declaring 1 element instead failed in LibTorch with its backtrace.
TEST_F(CraftedCheckpointTest, AStorageLargerOrSmallerThanItsRecordIsRefused) {
  ZipRecord& pickle = Record("archive/data.pkl");
  const std::string original = pickle.data;
  const std::string over = ar3l::testing::EditFirstStorage(original, "1", -1);
  ASSERT_FALSE(over.empty()) << "data.pkl no longer has the layout LibTorch 1.13 writes";
  pickle = ar3l::testing::StoredRecord("archive/data.pkl", over);
  Status status = RewardModels::Deserialize(Rebuilt(), &config_).status();
  EXPECT_EQ(status.ToString(),
            "INVALID_ARGUMENT: checkpoint: data.pkl storage '1' declares 1200 elements of 4 "
            "bytes; its record holds 64 bytes");

  pickle = ar3l::testing::StoredRecord("archive/data.pkl",
                                       ar3l::testing::EditFirstStorage(original, "", 1));
  status = RewardModels::Deserialize(Rebuilt(), &config_).status();
  EXPECT_EQ(status.ToString(),
            "INVALID_ARGUMENT: checkpoint: data.pkl storage '0' declares 1 elements of 4 bytes; "
            "its record holds 4800 bytes");
  ExpectOneLine(status, "numel 1");
}

// TorchScript that LibTorch compiled and ran while loading: a __setstate__ that allocates 1 GiB
// and fails (peak RSS +1 GiB, then a 10-line TorchScript traceback as the message).
TEST_F(CraftedCheckpointTest, CodeInACheckpointIsRefusedBeforeItRuns) {
  auto [layer, qualifier] = LayerClass();
  ASSERT_NE(layer, nullptr);
  std::string code = R"(class Module(Module):
  __parameters__ = ["weight", "bias", ]
  __buffers__ = []
  weight : Tensor
  bias : Tensor
  def __getstate__(self: CLASS) -> Dict[str, Tensor]:
    return {"weight": self.weight, "bias": self.bias}
  def __setstate__(self: CLASS, state: Dict[str, Tensor]) -> None:
    x = torch.ones([268435456])
    assert bool(torch.eq(torch.sum(x), 0.0)), "ran"
    self.weight = state["weight"]
    self.bias = state["bias"]
    return None
)";
  for (size_t at; (at = code.find("CLASS")) != std::string::npos;)
    code.replace(at, 5, qualifier + ".Module");
  *layer = ar3l::testing::StoredRecord(layer->name, code);
  const std::string debug_info = layer->name + ".debug_pkl";  // source ranges of the old text
  records_.erase(std::remove_if(records_.begin(), records_.end(),
                                [&](const ZipRecord& r) { return r.name == debug_info; }),
                 records_.end());
  const Measured loaded = DeserializeMeasured(Rebuilt(), &config_);
  EXPECT_EQ(loaded.status.code(), StatusCode::kInvalidArgument);
  const std::string file = layer->name.substr(layer->name.find("code/"));
  EXPECT_EQ(loaded.status.message(),
            "checkpoint: '" + file +
                "' line 6 is not a class header or an attribute declaration (checkpoints carry "
                "no TorchScript code)");
  ExpectOneLine(loaded.status, "__setstate__");
  EXPECT_LT(loaded.peak_growth, 100 * kMiB);
}

// Records LibTorch would read that OutputArchive never writes, names that collide under
// LibTorch's case-insensitive lookup, and metadata over the limits.
TEST_F(CraftedCheckpointTest, UnexpectedRecordsAreRefused) {
  const std::vector<ZipRecord> original = records_;
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"archive/model.json", "checkpoint: unexpected record 'model.json'"},
      {"archive/DATA.pkl", "checkpoint: record 'DATA.pkl' appears twice"},
      {"other/data/0", "checkpoint: record 'other/data/0' is outside the archive folder"},
      {"archive/constants/0", "checkpoint: unexpected record 'constants/0'"},
  };
  for (const auto& [name, message] : cases) {
    records_ = original;
    records_.push_back(ar3l::testing::StoredRecord(name, "{}"));
    const Status status = RewardModels::Deserialize(Rebuilt(), &config_).status();
    EXPECT_EQ(status.code(), StatusCode::kInvalidArgument) << name;
    EXPECT_EQ(status.message(), message);
  }
  records_ = original;
  Record("archive/data.pkl") =
      ar3l::testing::StoredRecord("archive/data.pkl", std::string(kMiB, '.'));
  EXPECT_EQ(RewardModels::Deserialize(Rebuilt(), &config_).status().message(),
            "checkpoint: record 'data.pkl' declares 1048576 bytes; metadata records are at most "
            "262144");
}

}  // namespace
}  // namespace ar3l::reward

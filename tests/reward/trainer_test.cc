// The trainer: reproducible from its seed, loss falls, bad pairs rejected, versions advance.
#include "services/reward/trainer.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <random>

#include "tests/support/synthetic_frames.h"

namespace ar3l::reward {
namespace {

// A small set of bar pairs at 84x84 with scripted labels (some -1 to exercise masking).
void AddBarPairs(PreferenceTrainer& trainer, int count, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> quality(0.0, 1.0);
  for (int i = 0; i < count; ++i) {
    const double a = quality(rng), b = quality(rng);
    const auto fa = ar3l::testing::ToModelInput(ar3l::testing::RenderBar(a, 84, i), 84, 84);
    const auto fb = ar3l::testing::ToModelInput(ar3l::testing::RenderBar(b, 84, i + 1000), 84, 84);
    const int label = std::abs(a - b) < 0.05 ? -1 : (b > a ? 1 : 0);
    ASSERT_TRUE(trainer.AddPair(fa.data(), fb.data(), label).ok());
  }
}

std::vector<float> Predictions(RewardModels& models) {
  const auto frame = ar3l::testing::ToModelInput(ar3l::testing::RenderBar(0.5, 84, 7), 84, 84);
  auto encoded = models.Encode(frame.data(), 1);
  EXPECT_TRUE(encoded.ok());
  std::vector<float> out = encoded->embeddings;
  out.push_back(encoded->absolute[0]);
  return out;
}

TEST(TrainerTest, SameSeedSameResultDifferentSeedDifferent) {
  std::vector<std::vector<float>> runs;
  std::vector<std::string> metrics;
  for (uint64_t seed : {3, 3, 4}) {
    ModelConfig config;
    config.seed = seed;
    auto trainer = PreferenceTrainer::Create(config);
    ASSERT_TRUE(trainer.ok());
    AddBarPairs(**trainer, 48, 1);
    auto m = (*trainer)->Train(4);
    ASSERT_TRUE(m.ok()) << m.status().ToString();
    metrics.push_back(m->ToJson());
    runs.push_back(Predictions(*(*trainer)->Snapshot()));
  }
  EXPECT_EQ(metrics[0], metrics[1]);
  EXPECT_EQ(runs[0], runs[1]);
  EXPECT_NE(runs[0], runs[2]);
}

TEST(TrainerTest, LossFallsAndAccuracyRises) {
  ModelConfig config;
  config.seed = 8;
  auto trainer = PreferenceTrainer::Create(config);
  ASSERT_TRUE(trainer.ok());
  AddBarPairs(**trainer, 128, 2);
  auto first = (*trainer)->Train(5);
  ASSERT_TRUE(first.ok());
  const TrainingMetrics start = *first;
  ASSERT_TRUE((*trainer)->Train(60).ok());
  auto last = (*trainer)->Train(10);
  ASSERT_TRUE(last.ok());
  std::printf("absolute loss %.3f -> %.3f, relative loss %.3f -> %.3f\n", start.absolute_loss,
              last->absolute_loss, start.relative_loss, last->relative_loss);
  EXPECT_LT(last->absolute_loss, start.absolute_loss);
  EXPECT_LT(last->relative_loss, start.relative_loss);
  EXPECT_GT(last->relative_accuracy, start.relative_accuracy);
  EXPECT_EQ(last->updates, 75u);
  EXPECT_EQ(last->labels_used, 128u);
}

TEST(TrainerTest, EqualOnlyLabelsTrainTheRelativeModelAndMaskTheAbsolute) {
  auto trainer = PreferenceTrainer::Create(ModelConfig{});
  ASSERT_TRUE(trainer.ok());
  const int n = (*trainer)->frame_floats();
  std::vector<float> a(n, 0.2f), b(n, 0.7f);
  for (int i = 0; i < 4; ++i) ASSERT_TRUE((*trainer)->AddPair(a.data(), b.data(), -1).ok());
  auto m = (*trainer)->Train(2);
  ASSERT_TRUE(m.ok()) << m.status().ToString();
  EXPECT_EQ(m->absolute_loss, 0.0);
  EXPECT_GT(m->relative_loss, 0.0);
}

TEST(TrainerTest, BadPairsAndCallsAreRejected) {
  auto trainer = PreferenceTrainer::Create(ModelConfig{});
  ASSERT_TRUE(trainer.ok());
  const int n = (*trainer)->frame_floats();
  std::vector<float> a(n, 0.5f), nan(n, 0.5f);
  nan[17] = std::nanf("");
  EXPECT_EQ((*trainer)->Train(1).status().code(), StatusCode::kFailedPrecondition);
  EXPECT_EQ((*trainer)->AddPair(a.data(), a.data(), 2).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ((*trainer)->AddPair(a.data(), nan.data(), 1).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ((*trainer)->AddPair(nullptr, a.data(), 1).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ((*trainer)->pair_count(), 0u);
  ASSERT_TRUE((*trainer)->AddPair(a.data(), a.data(), 0).ok());
  EXPECT_EQ((*trainer)->Train(0).status().code(), StatusCode::kInvalidArgument);
  EXPECT_TRUE((*trainer)->Train(1).ok());  // fewer pairs than a batch still trains
}

// should_stop is asked before each update; stopping after n is the same as Train(n), and
// stopping before the first changes nothing.
TEST(TrainerTest, StopsBetweenUpdatesWhenAsked) {
  std::vector<std::vector<float>> predictions;
  std::vector<std::string> metrics;
  for (bool stopped : {true, false}) {
    auto trainer = PreferenceTrainer::Create(ModelConfig{});
    ASSERT_TRUE(trainer.ok());
    AddBarPairs(**trainer, 32, 4);
    int asked = 0;
    auto m = stopped ? (*trainer)->Train(100000, nullptr, [&] { return ++asked > 3; })
                     : (*trainer)->Train(3);
    ASSERT_TRUE(m.ok()) << m.status().ToString();
    EXPECT_EQ(m->updates, 3u);
    if (stopped) {
      EXPECT_EQ(asked, 4);
    }
    auto none = (*trainer)->Train(5, nullptr, [] { return true; });
    ASSERT_TRUE(none.ok());
    EXPECT_EQ(none->ToJson(), m->ToJson());
    metrics.push_back(m->ToJson());
    predictions.push_back(Predictions(*(*trainer)->Snapshot()));
  }
  EXPECT_EQ(metrics[0], metrics[1]);
  EXPECT_EQ(predictions[0], predictions[1]);
}

TEST(TrainerTest, SnapshotsAreIndependentAndVersioned) {
  auto trainer = PreferenceTrainer::Create(ModelConfig{});
  ASSERT_TRUE(trainer.ok());
  AddBarPairs(**trainer, 32, 3);
  auto v1 = (*trainer)->Snapshot();
  const auto before = Predictions(*v1);
  ASSERT_TRUE((*trainer)->Train(3).ok());
  auto v2 = (*trainer)->Snapshot();
  EXPECT_EQ(v1->version(), 1u);
  EXPECT_EQ(v2->version(), 2u);
  EXPECT_EQ(Predictions(*v1), before);  // training never touches a published snapshot
  EXPECT_NE(Predictions(*v2), before);
}

// ---- pairs of stored frames (training_frames.h) -----------------------------------------

// Bar pairs as 8-bit CHW frames, numbered from 1 as the database's ids are.
struct StoredBars {
  std::vector<std::vector<uint8_t>> frames;  // frames[id - 1]
  std::vector<int> labels;                   // pair i: frames 2i + 1 and 2i + 2
};

StoredBars MakeStoredBars(int count, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> quality(0.0, 1.0);
  StoredBars bars;
  for (int i = 0; i < count; ++i) {
    const double a = quality(rng), b = quality(rng);
    for (const auto& [q, salt] : {std::pair{a, i}, {b, i + 1000}}) {
      const auto floats =
          ar3l::testing::ToModelInput(ar3l::testing::RenderBar(q, 84, salt), 84, 84);
      std::vector<uint8_t> pixels(floats.size());
      std::transform(floats.begin(), floats.end(), pixels.begin(), QuantizePixel);
      bars.frames.push_back(std::move(pixels));
    }
    bars.labels.push_back(std::abs(a - b) < 0.05 ? -1 : (b > a ? 1 : 0));
  }
  return bars;
}

// Frames read when drawn train exactly as frames held in memory: same draws, same pixels.
TEST(TrainerTest, StoredPairsTrainExactlyAsPairsInMemory) {
  const StoredBars bars = MakeStoredBars(32, 5);
  auto in_memory = PreferenceTrainer::Create(ModelConfig{});
  auto stored = PreferenceTrainer::Create(ModelConfig{});
  ASSERT_TRUE(in_memory.ok() && stored.ok());
  const size_t n = bars.frames[0].size();
  std::vector<float> a(n), b(n);
  for (size_t i = 0; i < bars.labels.size(); ++i) {
    // Pixels as the 8-bit values the in-memory path keeps, so both hold the same bytes.
    std::transform(bars.frames[2 * i].begin(), bars.frames[2 * i].end(), a.begin(),
                   [](uint8_t v) { return v / 255.0f; });
    std::transform(bars.frames[2 * i + 1].begin(), bars.frames[2 * i + 1].end(), b.begin(),
                   [](uint8_t v) { return v / 255.0f; });
    ASSERT_TRUE((*in_memory)->AddPair(a.data(), b.data(), bars.labels[i]).ok());
  }
  int loads = 0;
  // A cache of 10 frames against 64: most draws load.
  (*stored)->UseStoredFrames(10 * n, [&](int64_t id, uint8_t* chw) {
    ++loads;
    std::memcpy(chw, bars.frames.at(id - 1).data(), n);
    return Status::Ok();
  });
  for (size_t i = 0; i < bars.labels.size(); ++i) {
    ASSERT_TRUE((*stored)->AddStoredPair(2 * i + 1, 2 * i + 2, bars.labels[i]).ok());
  }
  EXPECT_EQ(loads, 0) << "adding pairs must not read frames";
  auto m1 = (*in_memory)->Train(2);
  auto m2 = (*stored)->Train(2);
  ASSERT_TRUE(m1.ok() && m2.ok()) << m2.status().ToString();
  EXPECT_EQ(m1->absolute_loss, m2->absolute_loss);
  EXPECT_EQ(m1->relative_loss, m2->relative_loss);
  EXPECT_EQ(Predictions(*(*in_memory)->Snapshot()), Predictions(*(*stored)->Snapshot()));
  EXPECT_GT(loads, 0);
  EXPECT_EQ((*stored)->frames().cached_frames(), 10u);
}

// A damaged stored frame drops the pairs that use it; training goes on with the others.
TEST(TrainerTest, AStoredFrameThatDoesNotLoadDropsItsPairs) {
  const StoredBars bars = MakeStoredBars(8, 6);
  auto trainer = PreferenceTrainer::Create(ModelConfig{});
  ASSERT_TRUE(trainer.ok());
  const size_t n = bars.frames[0].size();
  (*trainer)->UseStoredFrames(64 * n, [&](int64_t id, uint8_t* chw) {
    if (id == 3) return DataLossError("damaged row");
    std::memcpy(chw, bars.frames.at(id - 1).data(), n);
    return Status::Ok();
  });
  for (size_t i = 0; i < bars.labels.size(); ++i) {
    ASSERT_TRUE((*trainer)->AddStoredPair(2 * i + 1, 2 * i + 2, bars.labels[i]).ok());
  }
  ASSERT_TRUE((*trainer)->AddStoredPair(3, 16, 1).ok());  // frame 3 in a second pair
  auto metrics = (*trainer)->Train(2);
  ASSERT_TRUE(metrics.ok()) << metrics.status().ToString();
  EXPECT_EQ((*trainer)->dropped_pairs(), 2u);
  EXPECT_EQ((*trainer)->pair_count(), 7u);
  EXPECT_EQ(metrics->labels_used, 7u);

  EXPECT_EQ((*trainer)->AddStoredPair(0, 2, 1).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ((*trainer)->AddStoredPair(1, 2, 5).code(), StatusCode::kInvalidArgument);
  auto fresh = PreferenceTrainer::Create(ModelConfig{});
  ASSERT_TRUE(fresh.ok());
  EXPECT_EQ((*fresh)->AddStoredPair(1, 2, 1).code(), StatusCode::kFailedPrecondition);
}

TEST(TrainingFramesTest, TheCacheKeepsTheMostRecentlyUsedFramesWithinItsBudget) {
  const size_t bytes = 12;
  std::vector<int64_t> loaded;
  TrainingFrames frames(bytes, 2 * bytes, [&](int64_t id, uint8_t* chw) {
    loaded.push_back(id);
    std::memset(chw, static_cast<int>(id), bytes);
    return Status::Ok();
  });
  const uint8_t pinned[12] = {9, 9, 9, 9, 9, 9, 9, 9, 9, 9, 9, 9};
  const TrainingFrames::Handle memory = frames.AddInMemory(pinned);
  std::vector<uint8_t> out(5 * bytes);
  TrainingFrames::Handle failed = 0;
  using F = TrainingFrames;
  ASSERT_TRUE(frames
                  .Gather({F::Stored(1), F::Stored(2), F::Stored(1), memory, F::Stored(3)},
                          out.data(), &failed)
                  .ok());
  EXPECT_EQ(loaded, (std::vector<int64_t>{1, 2, 3}));  // 3 evicts 2, the least recent
  for (const auto& [index, value] : {std::pair{0, 1}, {1, 2}, {2, 1}, {3, 9}, {4, 3}}) {
    EXPECT_EQ(out[index * bytes], value) << index;
    EXPECT_EQ(out[index * bytes + bytes - 1], value) << index;
  }
  ASSERT_TRUE(frames.Gather({F::Stored(1), F::Stored(2)}, out.data(), &failed).ok());
  EXPECT_EQ(loaded, (std::vector<int64_t>{1, 2, 3, 2}));
  EXPECT_EQ(frames.cached_frames(), 2u);
  EXPECT_EQ(frames.loads(), 4u);
  EXPECT_EQ(frames.cache_hits(), 2u);
}

}  // namespace
}  // namespace ar3l::reward

namespace ar3l::reward {
namespace {

TEST(TrainerTest, RelabelStoredPairChangesOnlyThatPair) {
  auto trainer = PreferenceTrainer::Create(ModelConfig{});
  ASSERT_TRUE(trainer.ok());
  (*trainer)->UseStoredFrames(1 << 20, [](int64_t, uint8_t*) { return Status::Ok(); });
  ASSERT_TRUE((*trainer)->AddStoredPair(1, 2, 1).ok());
  ASSERT_TRUE((*trainer)->AddStoredPair(2, 1, 1).ok());
  auto changed = (*trainer)->RelabelStoredPair(1, 2, 0);
  ASSERT_TRUE(changed.ok());
  EXPECT_EQ(*changed, 1u);  // (2, 1) is another pair
  EXPECT_EQ(*(*trainer)->RelabelStoredPair(7, 8, 0), 0u);
  EXPECT_EQ((*trainer)->RelabelStoredPair(1, 2, 3).status().code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace ar3l::reward

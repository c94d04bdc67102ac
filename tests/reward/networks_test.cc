// Shapes and semantics of the networks: the paper's CNN, ResNet-18, ensembles, losses.
#include <ATen/CPUGeneratorImpl.h>
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cstring>

#include "services/reward/nn/model_set.h"
#include "services/reward/reward_models.h"

namespace ar3l::reward {
namespace {

torch::Tensor RandomImages(int64_t n, int64_t h, int64_t w, uint64_t seed) {
  at::Generator generator = at::detail::createCPUGenerator(seed);
  return torch::rand({n, 3, h, w}, generator);
}

TEST(CnnEncoderTest, FlattenWidthIs512At84AndFollowsTheInput) {
  torch::NoGradGuard no_grad;
  nn::CnnEncoderImpl at84(84, 84);
  EXPECT_EQ(at84.output_dim(), 512);
  EXPECT_EQ(at84.forward(RandomImages(2, 84, 84, 1)).sizes(), (std::vector<int64_t>{2, 512}));
  nn::CnnEncoderImpl wide(128, 96);  // sides 4 x 3 after the four convs
  EXPECT_EQ(wide.output_dim(), 128 * 4 * 3);
  EXPECT_EQ(wide.forward(RandomImages(1, 96, 128, 2)).sizes(), (std::vector<int64_t>{1, 1536}));
}

TEST(CnnEncoderTest, LayersAreThePapers) {
  nn::CnnEncoderImpl encoder(84, 84);
  std::vector<std::vector<int64_t>> shapes;
  for (const auto& p : encoder.named_parameters()) {
    if (p.key().find("weight") != std::string::npos) shapes.push_back(p.value().sizes().vec());
  }
  const std::vector<std::vector<int64_t>> expected = {
      {16, 3, 5, 5}, {32, 16, 3, 3}, {64, 32, 3, 3}, {128, 64, 3, 3}};
  EXPECT_EQ(shapes, expected);
}

TEST(CnnEncoderTest, PackedInferenceCopyMatchesTheEagerEncoder) {
  if (!nn::PackedCnnEncoder::Supported()) GTEST_SKIP() << "LibTorch built without oneDNN";
  torch::NoGradGuard no_grad;
  nn::CnnEncoderImpl encoder(84, 84);
  nn::ResetParameters(encoder, 11);
  const nn::PackedCnnEncoder packed(encoder, InferencePrecision::kFp32);
  for (int64_t batch : {1, 5, 64}) {
    const torch::Tensor x = RandomImages(batch, 84, 84, 12);
    const torch::Tensor got =
        packed.forward(nn::PackedCnnEncoder::ToPacked(x, InferencePrecision::kFp32));
    EXPECT_EQ(got.sizes(), (std::vector<int64_t>{batch, 512}));
    EXPECT_TRUE(torch::allclose(got, encoder.forward(x), 1e-4, 1e-5)) << batch;
  }
}

TEST(RewardModelsTest, EncodeMatchesTheEagerEnsembles) {
  ModelConfig config;
  config.seed = 21;
  auto models = RewardModels::Create(config);
  ASSERT_TRUE(models.ok());
  nn::ModelSet nets(config);  // same seed: same weights as the snapshot
  nets.SetTraining(false);
  torch::NoGradGuard no_grad;
  const torch::Tensor x = RandomImages(6, 84, 84, 13).contiguous();
  auto encoded = (*models)->Encode(x.data_ptr<float>(), 6);
  ASSERT_TRUE(encoded.ok());
  const torch::Tensor absolute = torch::from_blob(encoded->absolute.data(), {6});
  const torch::Tensor embeddings = torch::from_blob(encoded->embeddings.data(), {6, 3, 128});
  EXPECT_TRUE(torch::allclose(absolute, nets.absolute->forward(x), 1e-4, 1e-5));
  EXPECT_TRUE(torch::allclose(embeddings, nets.relative->embed(x).permute({1, 0, 2}), 1e-4, 1e-5));
}

// bf16 snapshots: the fused encoders give fp32's answers to bf16's precision. In both
// precisions a frame's outputs do not depend on the pass it is in (how many frames, where in
// the pass, how they are split over the pool's threads), so a relabelled frame gets the bits
// it got live (relabeler_test.cc).
TEST(RewardModelsTest, Bf16EncodeIsCloseToFp32AndBatchIndependent) {
  if (!InferencePrecisionSupported(InferencePrecision::kBf16))
    GTEST_SKIP() << "no AVX-512 BF16 on this CPU";
  ModelConfig config;
  config.seed = 23;
  auto fp32 = RewardModels::Create(config);
  config.inference_precision = InferencePrecision::kBf16;
  auto bf16 = RewardModels::Create(config);
  ASSERT_TRUE(fp32.ok() && bf16.ok());
  ASSERT_EQ((*bf16)->inference_precision(), InferencePrecision::kBf16);
  constexpr int kFrames = 70;
  const torch::Tensor x = RandomImages(kFrames, 84, 84, 14).contiguous();
  const float* frames = x.data_ptr<float>();
  const int floats = (*bf16)->frame_floats();
  auto reference = (*fp32)->Encode(frames, kFrames);
  ComputePool pool(2);
  auto all = (*bf16)->Encode(frames, kFrames, &pool);
  ASSERT_TRUE(reference.ok() && all.ok());
  for (int i = 0; i < kFrames; ++i) {
    EXPECT_NEAR(all->absolute[i], reference->absolute[i], 0.01) << i;
  }
  const int width = all->embedding_width;
  for (size_t j = 0; j < all->embeddings.size(); ++j) {
    ASSERT_NEAR(all->embeddings[j], reference->embeddings[j], 0.02) << j;
  }
  // The same frames in passes of other sizes, with and without the pool, in both precisions.
  for (const RewardModels* models : {fp32->get(), bf16->get()}) {
    auto whole = models->Encode(frames, kFrames, &pool);
    ASSERT_TRUE(whole.ok());
    for (int batch : {1, 3, 16, 33}) {
      for (ComputePool* p : {static_cast<ComputePool*>(nullptr), &pool}) {
        for (int begin = 0; begin + batch <= kFrames; begin += batch) {
          auto part = models->Encode(frames + size_t(begin) * floats, batch, p);
          ASSERT_TRUE(part.ok());
          for (int i = 0; i < batch; ++i) {
            ASSERT_EQ(part->absolute[i], whole->absolute[begin + i]) << batch << " " << begin + i;
            ASSERT_EQ(0, std::memcmp(part->embedding(i), whole->embedding(begin + i),
                                     sizeof(float) * width))
                << InferencePrecisionName(models->inference_precision()) << ", batch " << batch
                << ", frame " << begin + i;
          }
        }
      }
    }
  }
}

TEST(ResNet18EncoderTest, GivesA512WideFeature) {
  torch::NoGradGuard no_grad;
  nn::ResNet18EncoderImpl encoder;
  encoder.eval();
  EXPECT_EQ(encoder.forward(RandomImages(2, 84, 84, 3)).sizes(), (std::vector<int64_t>{2, 512}));
  int64_t convs = 0;
  for (const auto& p : encoder.named_parameters()) {
    if (p.value().dim() == 4 && p.value().size(2) == 3) ++convs;
  }
  EXPECT_EQ(convs, 16);  // 8 BasicBlocks x 2 3x3 convs
}

TEST(EnsembleTest, AbsoluteIsTheMeanOfMembersAndBounded) {
  torch::NoGradGuard no_grad;
  ModelConfig config;
  nn::ModelSet nets(config);
  nets.SetTraining(false);
  const torch::Tensor x = RandomImages(4, 84, 84, 4);
  const torch::Tensor members = nets.absolute->member_scores(x);
  EXPECT_EQ(members.sizes(), (std::vector<int64_t>{3, 4}));
  EXPECT_TRUE(torch::allclose(nets.absolute->forward(x), members.mean(0)));
  EXPECT_TRUE((members.abs() < 1).all().item<bool>());
}

TEST(EnsembleTest, RelativeAveragesLogitsBeforeSoftmax) {
  torch::NoGradGuard no_grad;
  ModelConfig config;
  nn::ModelSet nets(config);
  nets.SetTraining(false);
  const torch::Tensor a = RandomImages(3, 84, 84, 5), b = RandomImages(3, 84, 84, 6);
  const torch::Tensor ea = nets.relative->embed(a), eb = nets.relative->embed(b);
  EXPECT_EQ(ea.sizes(), (std::vector<int64_t>{3, 3, 128}));
  EXPECT_TRUE((ea.abs() <= 1).all().item<bool>());  // tanh embedding
  torch::Tensor sum = torch::zeros({3, 2});
  for (size_t m = 0; m < 3; ++m) {
    const torch::Tensor direct = nets.relative->member(m)->forward(a, b);
    EXPECT_TRUE(torch::allclose(direct, nets.relative->member(m)->compare(ea[m], eb[m])));
    sum += direct;
  }
  EXPECT_TRUE(torch::allclose(nets.relative->compare(ea, eb), sum / 3, 1e-5, 1e-6));
}

TEST(LossTest, BradleyTerryMasksEqualLabels) {
  const torch::Tensor r1 = torch::tensor({0.2f, 0.9f}), r2 = torch::tensor({0.7f, -0.3f});
  const auto both = nn::BradleyTerryLoss(r1, r2, torch::tensor({1L, -1L}));
  const auto first =
      nn::BradleyTerryLoss(r1.slice(0, 0, 1), r2.slice(0, 0, 1), torch::tensor({1L}));
  EXPECT_EQ(both.counted, 1);
  EXPECT_EQ(both.correct, 1);
  EXPECT_NEAR(both.loss.item<float>(), first.loss.item<float>(), 1e-6);
  // -log(e^0.7 / (e^0.2 + e^0.7))
  EXPECT_NEAR(first.loss.item<float>(), std::log(1 + std::exp(-0.5)), 1e-6);
  const auto none = nn::BradleyTerryLoss(r1, r2, torch::tensor({-1L, -1L}));
  EXPECT_EQ(none.counted, 0);
  EXPECT_EQ(none.loss.item<float>(), 0.0f);
}

TEST(LossTest, RelativeTreatsEqualAsNotBetter) {
  const torch::Tensor logits = torch::tensor({{0.3f, 1.2f}, {2.0f, -1.0f}});
  const auto equal = nn::RelativeLoss(logits, torch::tensor({1L, -1L}));
  const auto zero = nn::RelativeLoss(logits, torch::tensor({1L, 0L}));
  EXPECT_NEAR(equal.loss.item<float>(), zero.loss.item<float>(), 1e-7);
  EXPECT_EQ(equal.correct, 2);
  EXPECT_EQ(equal.counted, 2);
}

TEST(InitTest, SeededAndIndependentOfGlobalState) {
  ModelConfig config;
  config.seed = 9;
  torch::manual_seed(1);
  nn::ModelSet a(config);
  torch::manual_seed(2);
  nn::ModelSet b(config);
  config.seed = 10;
  nn::ModelSet c(config);
  const auto pa = a.relative->parameters(), pb = b.relative->parameters(),
             pc = c.relative->parameters();
  for (size_t i = 0; i < pa.size(); ++i) EXPECT_TRUE(torch::equal(pa[i], pb[i]));
  EXPECT_FALSE(torch::equal(pa[0], pc[0]));
  // Members of one ensemble start from different weights.
  EXPECT_FALSE(
      torch::equal(a.absolute->member(0)->parameters()[0], a.absolute->member(1)->parameters()[0]));
}

TEST(RewardModelsTest, EncodeAndCompareMatchTheNetworks) {
  auto models = RewardModels::Create(ModelConfig{});
  ASSERT_TRUE(models.ok());
  const torch::Tensor x = RandomImages(3, 84, 84, 7).contiguous();
  auto encoded = (*models)->Encode(x.data_ptr<float>(), 3);
  ASSERT_TRUE(encoded.ok()) << encoded.status().ToString();
  EXPECT_EQ(encoded->embedding_width, 3 * 128);
  EXPECT_EQ(encoded->embeddings.size(), 3u * 3 * 128);
  // A frame's embedding does not depend on the batch it was encoded in (so caching is exact).
  auto alone = (*models)->Encode(x.data_ptr<float>() + 2 * 3 * 84 * 84, 1);
  ASSERT_TRUE(alone.ok());
  for (int j = 0; j < 384; ++j) EXPECT_NEAR(alone->embeddings[j], encoded->embedding(2)[j], 1e-5);
  EXPECT_NEAR(alone->absolute[0], encoded->absolute[2], 1e-5);

  auto ab = (*models)->Compare(encoded->embedding(0), encoded->embedding(1), 1);
  auto ba = (*models)->Compare(encoded->embedding(1), encoded->embedding(0), 1);
  ASSERT_TRUE(ab.ok() && ba.ok());
  EXPECT_NEAR((*ab)[0].forward.better + (*ab)[0].forward.not_better, 1.0f, 1e-6);
  EXPECT_FLOAT_EQ((*ab)[0].forward.better, (*ba)[0].backward.better);
  EXPECT_FLOAT_EQ((*ab)[0].backward.better, (*ba)[0].forward.better);
}

TEST(RewardModelsTest, RejectsMissingInput) {
  auto models = RewardModels::Create(ModelConfig{});
  ASSERT_TRUE(models.ok());
  EXPECT_EQ((*models)->Encode(nullptr, 2).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ((*models)->Compare(nullptr, nullptr, 1).status().code(), StatusCode::kInvalidArgument);
  EXPECT_TRUE((*models)->Encode(nullptr, 0).ok());
  ModelConfig bad;
  bad.input_width = 10;
  EXPECT_EQ(RewardModels::Create(bad).status().code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace ar3l::reward

#include "services/reward/model_config.h"

#include <gtest/gtest.h>

namespace ar3l::reward {
namespace {

TEST(ModelConfigTest, DefaultsAreThePapers) {
  const ModelConfig config;
  EXPECT_EQ(config.backbone, Backbone::kCnn);
  EXPECT_EQ(config.input_width, 84);
  EXPECT_EQ(config.ensemble_size, 3);
  EXPECT_EQ(config.embedding_dim, 128);
  EXPECT_EQ(config.batch_size, 32);
  EXPECT_DOUBLE_EQ(config.learning_rate, 3e-4);
  EXPECT_TRUE(config.Validate().ok());
}

TEST(ModelConfigTest, CnnFlattenFollowsTheInputSize) {
  EXPECT_EQ(CnnOutputSide(84), 2);  // 128 * 2 * 2 = 512, the paper's flatten width
  EXPECT_EQ(CnnOutputSide(128), 4);
  EXPECT_EQ(CnnOutputSide(47), 1);
  EXPECT_LE(CnnOutputSide(46), 0);
}

TEST(ModelConfigTest, TextRoundTrip) {
  ModelConfig config;
  config.backbone = Backbone::kResNet18;
  config.input_width = 96;
  config.input_height = 64;
  config.ensemble_size = 5;
  config.learning_rate = 1e-4;
  config.seed = 1234567890123ULL;
  auto parsed = ModelConfig::FromText(config.ToText());
  ASSERT_TRUE(parsed.ok()) << parsed.status().ToString();
  EXPECT_EQ(parsed->ToText(), config.ToText());
  EXPECT_TRUE(parsed->ArchitectureMismatch(config).empty());
}

struct BadConfig {
  const char* name;
  void (*mutate)(ModelConfig&);
  const char* message_part;
};

class ModelConfigValidationTest : public ::testing::TestWithParam<BadConfig> {};

TEST_P(ModelConfigValidationTest, RejectedWithANamedReason) {
  ModelConfig config;
  GetParam().mutate(config);
  const Status status = config.Validate();
  EXPECT_EQ(status.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(status.message().find(GetParam().message_part), std::string::npos) << status.message();
}

INSTANTIATE_TEST_SUITE_P(
    Table, ModelConfigValidationTest,
    ::testing::Values(
        BadConfig{"zero_width", [](ModelConfig& c) { c.input_width = 0; }, "model input"},
        BadConfig{"huge_height", [](ModelConfig& c) { c.input_height = 100000; }, "model input"},
        BadConfig{"too_small_for_cnn", [](ModelConfig& c) { c.input_width = 40; }, ">= 47"},
        BadConfig{"no_members", [](ModelConfig& c) { c.ensemble_size = 0; }, "ensemble_size"},
        BadConfig{"bad_lr", [](ModelConfig& c) { c.learning_rate = -1; }, "learning_rate"},
        BadConfig{"bad_batch", [](ModelConfig& c) { c.batch_size = 0; }, "batch_size"}),
    [](const auto& info) { return std::string(info.param.name); });

TEST(ModelConfigTest, FromTextRejectsGarbage) {
  EXPECT_EQ(ModelConfig::FromText("backbone=vgg").status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(ModelConfig::FromText("input_width=abc").status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(ModelConfig::FromText("nonsense").status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(ModelConfig::FromText("colour=blue").status().code(), StatusCode::kInvalidArgument);
}

TEST(ModelConfigTest, MismatchNamesTheField) {
  ModelConfig a, b;
  b.ensemble_size = 5;
  EXPECT_NE(a.ArchitectureMismatch(b).find("ensemble_size"), std::string::npos);
  b = a;
  b.learning_rate = 1e-3;  // training settings are not architecture
  EXPECT_TRUE(a.ArchitectureMismatch(b).empty());
}

}  // namespace
}  // namespace ar3l::reward

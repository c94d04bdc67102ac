#include "services/reward/model_config.h"

#include <gtest/gtest.h>

#include <string>
#include <utility>
#include <vector>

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

TEST(ModelConfigTest, SeedsOfTheWholeUint64RangeRoundTrip) {
  // The proto's seed is uint64: seeds >= 2^63 are valid and must survive ToText/FromText
  // (stored sessions are read back this way on every restart).
  for (const uint64_t seed : {uint64_t{1} << 63, ~uint64_t{0}}) {
    ModelConfig config;
    config.seed = seed;
    auto parsed = ModelConfig::FromText(config.ToText());
    ASSERT_TRUE(parsed.ok()) << seed << ": " << parsed.status().ToString();
    EXPECT_EQ(parsed->seed, seed);
    EXPECT_EQ(parsed->ToText(), config.ToText());
  }
}

// `field=value` replaced in the default config's text.
std::string WithField(const std::string& field, const std::string& value) {
  std::string text = ModelConfig().ToText();
  const size_t start = text.find(field + "=");
  const size_t end = text.find(';', start);
  return text.replace(start, (end == std::string::npos ? text.size() : end) - start,
                      field + "=" + value);
}

TEST(ModelConfigTest, FromTextRejectsTrailingGarbageAndBadSigns) {
  ASSERT_TRUE(ModelConfig::FromText(WithField("learning_rate", "0.001")).ok());
  for (const auto& [field, value] : std::vector<std::pair<std::string, std::string>>{
           {"learning_rate", "0.001abc"},
           {"learning_rate", "0.001 "},
           {"learning_rate", ""},
           {"input_width", "84px"},
           {"input_width", " 84"},
           {"batch_size", "32.5"},
           {"seed", "-1"},  // would wrap to 2^64-1 with stoull
           {"seed", "+1"},
           {"seed", "12x"},
           {"seed", "18446744073709551616"}}) {  // 2^64
    const Status status = ModelConfig::FromText(WithField(field, value)).status();
    EXPECT_EQ(status.code(), StatusCode::kInvalidArgument) << field << "='" << value << "'";
    EXPECT_NE(status.message().find(field), std::string::npos) << status.message();
  }
}

TEST(ModelConfigTest, FromTextRejectsSizesOutsideInt) {
  // 2^32 + 84 would narrow to 84 with a plain cast and pass Validate.
  for (const std::string field : {"input_width", "input_height", "ensemble_size", "embedding_dim",
                                  "head_hidden", "batch_size"}) {
    for (const std::string value : {"4294967380", "-4294967212", "9223372036854775808"}) {
      const Status status = ModelConfig::FromText(WithField(field, value)).status();
      EXPECT_EQ(status.code(), StatusCode::kInvalidArgument) << field << "=" << value;
      EXPECT_NE(status.message().find(field + "='" + value + "'"), std::string::npos)
          << status.message();
      EXPECT_NE(status.message().find("out of range"), std::string::npos) << status.message();
    }
  }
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

// The order-swapped double check without servers: the swap of labels, the agreement rule, how
// both orders' answers and costs are combined, the --double-check flag, and the scripted
// teacher asked in both orders.
#include "services/labeler/core/double_check.h"

#include <gtest/gtest.h>

#include <opencv2/core.hpp>

#include "common/codec.h"
#include "services/labeler/core/cli_options.h"
#include "services/labeler/core/labeler.h"

namespace ar3l::labeler {
namespace {

PairResult Answer(int label, const std::string& text, uint32_t latency = 10, bool cached = false) {
  PairResult result;
  result.label = label;
  result.raw_answers = {text};
  result.latency_ms = latency;
  result.input_tokens = 100;
  result.output_tokens = 1;
  result.attempts = cached ? 0 : 1;
  result.cached = cached;
  return result;
}

TEST(DoubleCheckTest, SwapLabelExchangesFirstAndSecondAndKeepsEqual) {
  EXPECT_EQ(SwapLabel(1), 0);
  EXPECT_EQ(SwapLabel(0), 1);
  EXPECT_EQ(SwapLabel(-1), -1);
}

TEST(DoubleCheckTest, AgreeingOrdersKeepTheLabel) {
  // Image 2 better as asked; swapped, Image 1 (the same frame) better.
  PairResult both = CombineOrders(Answer(1, "2"), Answer(0, "1", 20));
  ASSERT_TRUE(both.label.has_value());
  EXPECT_EQ(*both.label, 1);
  EXPECT_FALSE(both.inconsistent);
  EXPECT_TRUE(both.double_checked);
  EXPECT_TRUE(both.invalid_reason.empty());
  ASSERT_EQ(both.raw_answers.size(), 2u);
  EXPECT_EQ(both.raw_answers[0], "[as asked: Image 1 = first, Image 2 = second]\n2");
  EXPECT_EQ(both.raw_answers[1], "[swapped: Image 1 = second, Image 2 = first]\n1");
  EXPECT_EQ(both.latency_ms, 30u);
  EXPECT_EQ(both.input_tokens, 200u);
  EXPECT_EQ(both.output_tokens, 2u);
  EXPECT_EQ(both.attempts, 2u);
  EXPECT_FALSE(both.cached);

  PairResult first = CombineOrders(Answer(0, "1"), Answer(1, "2"));
  EXPECT_EQ(first.label, 0);
  PairResult equal = CombineOrders(Answer(-1, "0"), Answer(-1, "0"));
  EXPECT_EQ(equal.label, -1);  // both unsure: the pair is "equal"
}

TEST(DoubleCheckTest, DisagreeingOrdersAreInconsistentAndNameBothAnswers) {
  // The position-biased VLM: "Image 2" both times.
  PairResult biased = CombineOrders(Answer(1, "2"), Answer(1, "Image 2"));
  EXPECT_FALSE(biased.label.has_value());
  EXPECT_TRUE(biased.inconsistent);
  EXPECT_EQ(biased.invalid_reason,
            "inconsistent: as asked Image 2 better (label 1); swapped Image 2 better (label 1), "
            "i.e. Image 1 better (label 0) for the pair as asked");
  EXPECT_EQ(biased.raw_answers.size(), 2u);
  EXPECT_EQ(CombineOrders(Answer(0, "1"), Answer(0, "1")).inconsistent, true);
}

TEST(DoubleCheckTest, OneUnsureAndOneDecisiveAnswerIsInconsistent) {
  for (const auto& [asked, swapped] :
       {std::pair{-1, 0}, std::pair{-1, 1}, std::pair{1, -1}, std::pair{0, -1}}) {
    PairResult result = CombineOrders(Answer(asked, "a"), Answer(swapped, "b"));
    EXPECT_FALSE(result.label.has_value()) << asked << " " << swapped;
    EXPECT_TRUE(result.inconsistent) << asked << " " << swapped;
    EXPECT_EQ(result.invalid_reason.rfind("inconsistent: ", 0), 0u) << result.invalid_reason;
    EXPECT_NE(result.invalid_reason.find("equal or unsure (label -1)"), std::string::npos);
  }
}

TEST(DoubleCheckTest, CachedOnlyWhenBothOrdersCameFromTheCache) {
  EXPECT_TRUE(CombineOrders(Answer(1, "2", 0, true), Answer(0, "1", 0, true)).cached);
  EXPECT_FALSE(CombineOrders(Answer(1, "2", 0, true), Answer(0, "1", 5, false)).cached);
}

TEST(DoubleCheckTest, SwappedInvalidAnswerGivesNoLabelAndSaysWhichOrder) {
  PairResult swapped;
  swapped.raw_answers = {"I am not sure what you mean."};
  swapped.invalid_reason = "unparseable answer";
  PairResult result = SwappedInvalid(Answer(1, "2"), swapped);
  EXPECT_FALSE(result.label.has_value());
  EXPECT_FALSE(result.inconsistent);
  EXPECT_EQ(result.invalid_reason, "swapped order: unparseable answer");
  ASSERT_EQ(result.raw_answers.size(), 2u);
  EXPECT_EQ(result.raw_answers[1].rfind("[swapped: ", 0), 0u);
}

StatusOr<CommonOptions> Parse(const std::vector<std::string>& args) {
  FlagSet set(LabelerWording());
  CommonFlags common(&set);
  AR3L_RETURN_IF_ERROR(set.Parse(args));
  return common.Finish();
}

TEST(DoubleCheckTest, FlagIsASwitchWithClearErrors) {
  EXPECT_FALSE(Parse({})->labeler.double_check);
  EXPECT_TRUE(Parse({"--double-check"})->labeler.double_check);
  EXPECT_TRUE(Parse({"--double-check=true"})->labeler.double_check);
  EXPECT_FALSE(Parse({"--double-check", "--double-check=false"})->labeler.double_check);
  // With the scripted teacher too: its mistakes are independent per question, so the check
  // filters them (at no cost) as it would a noisy VLM's.
  EXPECT_TRUE(Parse({"--backend", "scripted", "--double-check"})->labeler.double_check);
  for (const std::string bad : {"yes", "1", "on", "True"}) {
    auto parsed = Parse({"--double-check=" + bad});
    ASSERT_FALSE(parsed.ok()) << bad;
    EXPECT_EQ(parsed.status().code(), StatusCode::kInvalidArgument);
    EXPECT_EQ(parsed.status().message(),
              "--double-check: \"" + bad + "\" is not true or false (the bare flag means true)");
  }
}

std::string Png(int value) {
  cv::Mat rgb(16, 16, CV_8UC3, cv::Scalar(value, 255 - value, value / 2));
  return *EncodeRgb(rgb, ImageEncoding::kPng);
}

ImageView View(const std::string& bytes) {
  ImageView view;
  view.encoding = ImageEncoding::kPng;
  view.data = reinterpret_cast<const uint8_t*>(bytes.data());
  view.size = bytes.size();
  return view;
}

TEST(DoubleCheckTest, ScriptedTeacherIsAskedWithTheGroundTruthSwapped) {
  LabelerOptions options;
  options.double_check = true;
  auto labeler = Labeler::Create(options, {BackendConfig{}}, nullptr);
  ASSERT_TRUE(labeler.ok()) << labeler.status().ToString();
  const std::string a = Png(10), b = Png(200);
  PairRequest request;
  request.goal = "reach the top";
  request.first = View(a);
  request.second = View(b);
  for (const auto& [gt1, gt2, expected] : {std::tuple{1.0, 2.0, 1}, std::tuple{2.0, 1.0, 0}}) {
    request.ground_truth_first = gt1;
    request.ground_truth_second = gt2;
    auto result = (*labeler)->LabelPair(request);
    ASSERT_TRUE(result.ok()) << result.status().ToString();
    EXPECT_EQ(result->label, expected) << result->invalid_reason;
    EXPECT_TRUE(result->double_checked);
  }
  // A tie: B-Pref says "not better" in both orders, 0 as asked and 0 swapped (1 mapped back).
  request.ground_truth_first = request.ground_truth_second = 1.0;
  auto tie = (*labeler)->LabelPair(request);
  ASSERT_TRUE(tie.ok());
  EXPECT_TRUE(tie->inconsistent);
  EXPECT_EQ((*labeler)->counters().inconsistent_answers.load(), 1u);
  // The labels counters count pairs, not conversations.
  EXPECT_EQ((*labeler)->counters().labels_second_better.load(), 1u);
  EXPECT_EQ((*labeler)->counters().labels_first_better.load(), 1u);
}

}  // namespace
}  // namespace ar3l::labeler

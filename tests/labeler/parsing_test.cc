// Prompts as the paper's appendix words them, and the answer parser over what models write.
#include <gtest/gtest.h>

#include "services/labeler/core/answer_parser.h"
#include "services/labeler/core/prompts.h"

namespace ar3l::labeler {
namespace {

TEST(PromptsTest, StylesParseAndPrint) {
  for (const char* name : {"S1", "S2", "S2+CoT", "S1_2", "S2_2"}) {
    auto style = ParsePromptStyle(name);
    ASSERT_TRUE(style.ok()) << name;
    EXPECT_STREQ(PromptStyleName(*style), name);
  }
  EXPECT_EQ(*ParsePromptStyle("s2_cot"), PromptStyle::kS2Cot);
  auto bad = ParsePromptStyle("S3");
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(bad.status().message().find("S3"), std::string::npos);
}

TEST(PromptsTest, SingleStageTextsAreThePapers) {
  EXPECT_EQ(UserTurns(PromptStyle::kS1, "balance the pole"),
            std::vector<std::string>{
                "The goal is balance the pole. Is the goal better achieved in Image 1 or Image 2? "
                "Relay a single line of 1 if the goal is better achieved in Image 1, or 2 if it is "
                "better achieved in Image 2. Reply 0 if the text is unsure or there is no "
                "difference."});
  EXPECT_EQ(UserTurns(PromptStyle::kS1Binary, "milk a cow"),
            std::vector<std::string>{"The goal is milk a cow. Is Image 2 more likely to achieve "
                                     "the goal? Reply a single line of 1 if yes, otherwise 0."});
  // A goal that already ends with a period does not get a second one.
  EXPECT_EQ(UserTurns(PromptStyle::kS1Binary, "Keep moving clockwise around the ring.")[0].rfind(
                "The goal is Keep moving clockwise around the ring. Is Image 2", 0),
            0u);
}

TEST(PromptsTest, MultiStageStylesAreConversations) {
  const auto s2 = UserTurns(PromptStyle::kS2, "hunt a cow");
  ASSERT_EQ(s2.size(), 2u);
  EXPECT_EQ(s2[0], "The goal is hunt a cow. Is the goal better achieved in Image 1 or Image 2?");
  EXPECT_EQ(s2[1].rfind("Based on the text above, Relay a single line of 1", 0), 0u);
  const auto cot = UserTurns(PromptStyle::kS2Cot, "hunt a cow");
  ASSERT_EQ(cot.size(), 4u);
  EXPECT_EQ(cot[0], "What is shown in Image 1?");
  EXPECT_EQ(cot[1], "What is shown in Image 2?");
  EXPECT_EQ(cot[2],
            "The goal is hunt a cow. Is there any difference between Image 1 and Image 2 in terms "
            "of achieving the goal?");
  EXPECT_EQ(cot[3], s2[1]);
  const auto s22 = UserTurns(PromptStyle::kS2Binary, "hunt a cow");
  ASSERT_EQ(s22.size(), 2u);
  EXPECT_EQ(s22[1], "Based on the text above, Reply a single line of 1 if yes, otherwise 0.");
}

struct ParseCase {
  const char* answer;
  PromptStyle style;
  int label;  // -2 = invalid
};

TEST(AnswerParserTest, ToleratesWhatModelsWrite) {
  const PromptStyle t = PromptStyle::kS1;
  const PromptStyle b = PromptStyle::kS1Binary;
  const std::vector<ParseCase> cases = {
      {"2", t, 1},
      {"1", t, 0},
      {"0", t, -1},
      {" 2 \n", t, 1},
      {"**2**", t, 1},
      {"Image 2", t, 1},
      {"Image 1", t, 0},
      {"The answer is:\n\n2", t, 1},
      {"Reasoning: image two shows the goal better achieved than image one.\nFinal answer: 2", t,
       1},
      {"```\n2\n```", t, 1},
      {"Image 1 does not achieve the goal as well as the other image.\n2", t, 1},
      {"2\n\nExplanation: the pole in Image 2 is upright, in Image 1 it falls.", t, 1},
      {"# Answer\n**1**", t, 0},
      {"Answer: 2.", t, 1},
      {"1", b, 1},
      {"0", b, 0},
      {"Yes.", b, 1},
      {"no", b, 0},
      {"Image 1 is worse than the other image, so the answer is yes.\n1", b, 1},
      {"2", b, -2},  // not a binary answer
      {"1 or 2", t, -2},
      {"I am not sure what you mean.", t, -2},
      {"", t, -2},
      {"   \n ", t, -2},
      {"The score is 0.5", t, -2},
      {"Image2 is better", t, -2},
  };
  for (const ParseCase& c : cases) {
    const ParsedAnswer parsed = ParseAnswer(c.answer, c.style);
    if (c.label == -2) {
      EXPECT_FALSE(parsed.label.has_value()) << "\"" << c.answer << "\" gave " << *parsed.label;
      EXPECT_FALSE(parsed.invalid_reason.empty()) << c.answer;
    } else {
      ASSERT_TRUE(parsed.label.has_value()) << "\"" << c.answer << "\": " << parsed.invalid_reason;
      EXPECT_EQ(*parsed.label, c.label) << "\"" << c.answer << "\"";
    }
  }
}

TEST(AnswerParserTest, MapsVerdictsPerMethodDetails) {
  // S1 family: 1 -> 0 (first better), 2 -> 1, 0 -> -1; binary: 1 -> 1, 0 -> 0.
  for (PromptStyle style : {PromptStyle::kS1, PromptStyle::kS2, PromptStyle::kS2Cot}) {
    EXPECT_EQ(*ParseAnswer("1", style).label, 0);
    EXPECT_EQ(*ParseAnswer("2", style).label, 1);
    EXPECT_EQ(*ParseAnswer("0", style).label, -1);
  }
  for (PromptStyle style : {PromptStyle::kS1Binary, PromptStyle::kS2Binary}) {
    EXPECT_EQ(*ParseAnswer("1", style).label, 1);
    EXPECT_EQ(*ParseAnswer("0", style).label, 0);
  }
}

}  // namespace
}  // namespace ar3l::labeler

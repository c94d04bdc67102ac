#include "services/labeler/core/prompts.h"

#include <algorithm>
#include <cctype>

namespace ar3l::labeler {
namespace {

std::string GoalSentence(std::string_view goal) {
  std::string sentence = "The goal is ";
  sentence += goal;
  // The paper's template ends the goal with a period; do not double one the user wrote.
  if (sentence.back() != '.') sentence += '.';
  return sentence;
}

constexpr char kTernaryReply[] =
    "Relay a single line of 1 if the goal is better achieved in Image 1, or 2 if it is better "
    "achieved in Image 2. Reply 0 if the text is unsure or there is no difference.";
constexpr char kBinaryQuestion[] = "Is Image 2 more likely to achieve the goal?";
constexpr char kBinaryReply[] = "Reply a single line of 1 if yes, otherwise 0.";

std::string Upper(std::string_view text) {
  std::string out(text);
  std::transform(out.begin(), out.end(), out.begin(),
                 [](unsigned char c) { return static_cast<char>(std::toupper(c)); });
  return out;
}

}  // namespace

StatusOr<PromptStyle> ParsePromptStyle(std::string_view name) {
  const std::string upper = Upper(name);
  if (upper == "S1") return PromptStyle::kS1;
  if (upper == "S2") return PromptStyle::kS2;
  if (upper == "S2+COT" || upper == "S2_COT" || upper == "S2-COT") return PromptStyle::kS2Cot;
  if (upper == "S1_2") return PromptStyle::kS1Binary;
  if (upper == "S2_2") return PromptStyle::kS2Binary;
  return InvalidArgumentError("unknown prompt style \"" + std::string(name) +
                              "\" (expected S1, S2, S2+CoT, S1_2 or S2_2)");
}

const char* PromptStyleName(PromptStyle style) {
  switch (style) {
    case PromptStyle::kS1: return "S1";
    case PromptStyle::kS2: return "S2";
    case PromptStyle::kS2Cot: return "S2+CoT";
    case PromptStyle::kS1Binary: return "S1_2";
    case PromptStyle::kS2Binary: return "S2_2";
  }
  return "S1";
}

bool IsBinary(PromptStyle style) {
  return style == PromptStyle::kS1Binary || style == PromptStyle::kS2Binary;
}

std::vector<std::string> UserTurns(PromptStyle style, std::string_view goal) {
  const std::string goal_sentence = GoalSentence(goal);
  const std::string ternary_stage2 = std::string("Based on the text above, ") + kTernaryReply;
  switch (style) {
    case PromptStyle::kS1:
      return {goal_sentence + " Is the goal better achieved in Image 1 or Image 2? " +
              kTernaryReply};
    case PromptStyle::kS2:
      return {goal_sentence + " Is the goal better achieved in Image 1 or Image 2?",
              ternary_stage2};
    case PromptStyle::kS2Cot:
      return {"What is shown in Image 1?", "What is shown in Image 2?",
              goal_sentence +
                  " Is there any difference between Image 1 and Image 2 in terms of achieving "
                  "the goal?",
              ternary_stage2};
    case PromptStyle::kS1Binary:
      return {goal_sentence + " " + kBinaryQuestion + " " + kBinaryReply};
    case PromptStyle::kS2Binary:
      return {goal_sentence + " " + kBinaryQuestion,
              std::string("Based on the text above, ") + kBinaryReply};
  }
  return {};
}

}  // namespace ar3l::labeler

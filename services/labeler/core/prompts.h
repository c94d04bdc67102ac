// The paper's prompt styles (appendix "Prompts") as conversations: which user turns are sent,
// in which order, and how the final answer maps to a label.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include "common/status.h"

namespace ar3l::labeler {

enum class PromptStyle {
  kS1,        // single stage: answer 1 / 2 / 0
  kS2,        // open question, then "Based on the text above, ..." 1 / 2 / 0
  kS2Cot,     // describe Image 1, describe Image 2, compare; then S2's stage 2
  kS1Binary,  // "S1_2": is Image 2 more likely to achieve the goal? 1 / 0
  kS2Binary,  // "S2_2": the open binary question, then "Based on the text above, ..." 1 / 0
};

// "S1", "S2", "S2+CoT", "S1_2", "S2_2" (case-insensitive; "S2_COT" and "S2-CoT" also accepted).
StatusOr<PromptStyle> ParsePromptStyle(std::string_view name);
const char* PromptStyleName(PromptStyle style);

// True for S1_2 and S2_2 (answers 1 = Image 2 better, 0 = not).
bool IsBinary(PromptStyle style);

// The user turns of one conversation, in order. The images go with the first turn (as "This is
// Image 1:" <image> "This is Image 2:" <image> <turn text>); every later turn is sent after
// the model's answer to the previous one. The last turn asks for the label.
std::vector<std::string> UserTurns(PromptStyle style, std::string_view goal);

// The text parts that introduce the two images.
inline constexpr char kImage1Intro[] = "This is Image 1:";
inline constexpr char kImage2Intro[] = "This is Image 2:";

}  // namespace ar3l::labeler

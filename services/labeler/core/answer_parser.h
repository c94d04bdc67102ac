// Turns a VLM's final answer text into a preference label, tolerating what models actually
// write: whitespace, Markdown (**2**, `2`, code fences, headings), "Image 2", "Answer: 2",
// a rationale before a final line. An answer that names no single verdict is invalid: it is
// counted, never turned into a label.
#pragma once

#include <optional>
#include <string>
#include <string_view>

#include "services/labeler/core/prompts.h"

namespace ar3l::labeler {

struct ParsedAnswer {
  // 1 = the second image is closer to the goal, 0 = the first one is, -1 = equal or unsure.
  std::optional<int> label;
  int verdict = -1;            // the digit the model gave (S1: 0/1/2, binary: 0/1); -1 if none
  std::string invalid_reason;  // set when `label` is not
};

// Rules: Markdown marks and punctuation are dropped; the last line that is a bare verdict
// ("2", "Image 2", "Final answer: **2**", binary "yes"/"no") decides; failing that, the last
// line holding allowed digits decides if they all agree, and is ambiguous (invalid) if not.
// Label mapping (method-details): S1/S2/S2+CoT answer 1 -> 0, 2 -> 1, 0 -> -1;
// S1_2/S2_2 answer 1 -> 1, 0 -> 0.
ParsedAnswer ParseAnswer(std::string_view text, PromptStyle style);

}  // namespace ar3l::labeler

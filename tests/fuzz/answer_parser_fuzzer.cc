// The answer parser (services/labeler/core/answer_parser.cc): a VLM's final answer text to a label.
//
// Input: a first byte picking the prompt style (S1, S2, S2+CoT, S1_2, S2_2 by value % 5), then
// the answer text (after fuzz::Expand).
#include "services/labeler/core/answer_parser.h"
#include "tests/fuzz/fuzz_support.h"

using namespace ar3l;
using namespace ar3l::labeler;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return -1;
  static constexpr PromptStyle kStyles[] = {PromptStyle::kS1, PromptStyle::kS2, PromptStyle::kS2Cot,
                                            PromptStyle::kS1Binary, PromptStyle::kS2Binary};
  const PromptStyle style = kStyles[data[0] % 5];
  const std::string text = fuzz::Expand(fuzz::AsText(data + 1, size - 1), size_t(64) << 10);
  const ParsedAnswer parsed = ParseAnswer(text, style);

  // Either a label or a reason, never both or neither.
  FUZZ_CHECK(parsed.label.has_value() != !parsed.invalid_reason.empty());
  if (!parsed.label) return 0;
  if (IsBinary(style)) {  // S1_2 / S2_2: 1 = Image 2 better, 0 = not
    FUZZ_CHECK(parsed.verdict == 0 || parsed.verdict == 1);
    FUZZ_CHECK(*parsed.label == parsed.verdict);
  } else {  // 1 -> 0, 2 -> 1, 0 -> -1
    FUZZ_CHECK(parsed.verdict >= 0 && parsed.verdict <= 2);
    FUZZ_CHECK(*parsed.label == (parsed.verdict == 0 ? -1 : parsed.verdict - 1));
  }
  return 0;
}

#include "services/labeler/core/double_check.h"

namespace ar3l::labeler {
namespace {

// A label in words, for the reasons people read in FailQueries and the batch results.
std::string Describe(int label) {
  if (label == 1) return "Image 2 better (label 1)";
  if (label == 0) return "Image 1 better (label 0)";
  return "equal or unsure (label -1)";
}

// Raw answers, latency, tokens and attempts of both orders; label and reason left to the caller.
PairResult Merged(const PairResult& asked, const PairResult& swapped) {
  PairResult out = MarkOrder(asked, /*swapped=*/false);
  const PairResult second = MarkOrder(swapped, /*swapped=*/true);
  out.raw_answers.insert(out.raw_answers.end(), second.raw_answers.begin(),
                         second.raw_answers.end());
  out.label.reset();
  out.invalid_reason.clear();
  out.latency_ms += swapped.latency_ms;
  out.input_tokens += swapped.input_tokens;
  out.output_tokens += swapped.output_tokens;
  out.attempts += swapped.attempts;
  out.cached = asked.cached && swapped.cached;
  return out;
}

}  // namespace

int SwapLabel(int label) { return label == 1 ? 0 : label == 0 ? 1 : -1; }

std::string OrderMarker(bool swapped) {
  return swapped ? "[swapped: Image 1 = second, Image 2 = first]"
                 : "[as asked: Image 1 = first, Image 2 = second]";
}

PairResult MarkOrder(PairResult result, bool swapped) {
  for (std::string& answer : result.raw_answers) answer = OrderMarker(swapped) + "\n" + answer;
  result.double_checked = true;
  return result;
}

PairResult CombineOrders(const PairResult& asked, const PairResult& swapped) {
  PairResult out = Merged(asked, swapped);
  const int as_asked = *asked.label;
  const int mapped = SwapLabel(*swapped.label);
  if (as_asked == mapped) {
    out.label = as_asked;
    return out;
  }
  out.inconsistent = true;
  out.invalid_reason = "inconsistent: as asked " + Describe(as_asked) + "; swapped " +
                       Describe(*swapped.label) + ", i.e. " + Describe(mapped) +
                       " for the pair as asked";
  return out;
}

PairResult SwappedInvalid(const PairResult& asked, const PairResult& swapped) {
  PairResult out = Merged(asked, swapped);
  out.invalid_reason = "swapped order: " + swapped.invalid_reason;
  return out;
}

}  // namespace ar3l::labeler

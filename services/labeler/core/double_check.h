// The order-swapped double check (`--double-check`): a pair is asked as given, (first,
// second), and swapped, (second, first); the swapped answer is mapped back and the label kept
// only when both agree. A VLM with a position bias ("Image 2" whatever the images) answers the
// two orders differently, so its biased answers are given back instead of becoming labels.
//
// Agreement is strict: the two mapped labels must be equal. One -1 (equal / unsure) and one
// decisive answer is inconsistent, not -1 and not the decisive one: an "equal" label trains the
// reward models too (a 0.5 target), and an answer that changes with the order of the images is
// no evidence for either reading. Both -1 is the label -1.
#pragma once

#include <string>

#include "services/labeler/core/labeler.h"

namespace ar3l::labeler {

// The label of the swapped question as a label of the pair as given: 1 <-> 0, -1 stays.
int SwapLabel(int label);

// "[as asked: Image 1 = first, Image 2 = second]" and "[swapped: Image 1 = second, Image 2 =
// first]": the line put before each raw answer of that order.
std::string OrderMarker(bool swapped);

// The result of a pair asked in one order, with every raw answer marked with the order (as
// stored with a label whose swapped question was never asked: an invalid first answer).
PairResult MarkOrder(PairResult result, bool swapped);

// The double-checked result of `asked` (first, second) and `swapped` (second, first), both
// with a label: the label when the mapped labels agree, else no label and an invalid reason
// starting "inconsistent:" that names both answers (as labels, never the raw text), with
// `inconsistent` set. Either way: raw answers of both orders, marked; latency, tokens and
// attempts summed; cached only when both came from the cache.
PairResult CombineOrders(const PairResult& asked, const PairResult& swapped);

// A swapped question without a label: the pair has none either; the reason says which order.
PairResult SwappedInvalid(const PairResult& asked, const PairResult& swapped);

}  // namespace ar3l::labeler

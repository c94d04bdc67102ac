// The B-Pref scripted teacher: labels a pair from the ground-truth scores the trainer sent with
// its frames, with B-Pref's noise models. It lets everything run with no VLM at all.
#pragma once

#include <cstdint>
#include <optional>
#include <random>
#include <string>

#include "common/mutex.h"
#include "common/status.h"

namespace ar3l::labeler {

struct ScriptedTeacherOptions {
  // Bradley-Terry sampling: P(second better) = sigmoid(beta * (gt2 - gt1)). 0 = a perfectly
  // rational teacher (always the higher score).
  double beta = 0;
  // Probability of flipping the label (B-Pref "mistake").
  double mistake = 0;
  // |gt2 - gt1| below this gives -1 (B-Pref "equal"); 0 = off (a tie is then 0, "not better").
  double equal_margin = 0;
  // Both scores below this: the pair is skipped, no label (B-Pref "skip"); unset = off.
  std::optional<double> skip_below;
  // > 0: scores are phases on a cycle of this period (e.g. 12 RingWorld positions). The second
  // frame is better when it is ahead of the first by less than half a period; beta and
  // equal_margin use the signed distance in (-period/2, period/2].
  double cyclic_period = 0;
  uint64_t seed = 1;
};

Status ValidateScriptedTeacherOptions(const ScriptedTeacherOptions& options);

struct ScriptedAnswer {
  std::optional<int> label;  // 1, 0 or -1; unset when skipped
  std::string skip_reason;   // set when skipped
  std::string rationale;     // e.g. "gt 3 -> 5 (+2)": stored as the raw answer
};

class ScriptedTeacher {
 public:
  explicit ScriptedTeacher(ScriptedTeacherOptions options);

  // FAILED_PRECONDITION when either score is missing or not finite.
  StatusOr<ScriptedAnswer> Label(std::optional<double> first, std::optional<double> second);

  const ScriptedTeacherOptions& options() const { return options_; }

 private:
  ScriptedTeacherOptions options_;
  Mutex mutex_;
  std::mt19937_64 rng_ AR3L_GUARDED_BY(mutex_);
};

}  // namespace ar3l::labeler

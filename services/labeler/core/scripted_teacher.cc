#include "services/labeler/core/scripted_teacher.h"

#include <cmath>
#include <cstdio>

namespace ar3l::labeler {
namespace {

// Signed distance from `first` to `second` on a cycle, in (-period/2, period/2].
double CyclicDelta(double first, double second, double period) {
  double delta = std::fmod(second - first, period);
  if (delta <= -period / 2) delta += period;
  if (delta > period / 2) delta -= period;
  return delta;
}

std::string Describe(double first, double second, double delta) {
  char text[128];
  std::snprintf(text, sizeof(text), "scripted: ground truth %.6g -> %.6g (%+.6g)", first, second,
                delta);
  return text;
}

}  // namespace

Status ValidateScriptedTeacherOptions(const ScriptedTeacherOptions& options) {
  if (!std::isfinite(options.beta) || options.beta < 0) {
    return InvalidArgumentError("scripted beta must be >= 0");
  }
  if (!(options.mistake >= 0 && options.mistake <= 1)) {
    return InvalidArgumentError("scripted mistake probability must be in [0, 1]");
  }
  if (!std::isfinite(options.equal_margin) || options.equal_margin < 0) {
    return InvalidArgumentError("scripted equal margin must be >= 0");
  }
  if (options.skip_below && !std::isfinite(*options.skip_below)) {
    return InvalidArgumentError("scripted skip threshold must be finite");
  }
  if (!std::isfinite(options.cyclic_period) || options.cyclic_period < 0) {
    return InvalidArgumentError("scripted cyclic period must be >= 0");
  }
  return Status::Ok();
}

ScriptedTeacher::ScriptedTeacher(ScriptedTeacherOptions options)
    : options_(options), rng_(options.seed) {}

StatusOr<ScriptedAnswer> ScriptedTeacher::Label(std::optional<double> first,
                                                std::optional<double> second) {
  if (!first || !second) {
    return FailedPreconditionError(
        "scripted teacher needs the ground-truth scores of both frames (send "
        "Observation.ground_truth)");
  }
  if (!std::isfinite(*first) || !std::isfinite(*second)) {
    return FailedPreconditionError("scripted teacher got a non-finite ground-truth score");
  }
  ScriptedAnswer answer;
  const double delta = options_.cyclic_period > 0
                           ? CyclicDelta(*first, *second, options_.cyclic_period)
                           : *second - *first;
  answer.rationale = Describe(*first, *second, delta);
  if (options_.skip_below && *first < *options_.skip_below && *second < *options_.skip_below) {
    answer.skip_reason = "scripted: skip (both scores below the skip threshold)";
    return answer;
  }
  if (options_.equal_margin > 0 && std::abs(delta) < options_.equal_margin) {
    answer.label = -1;
    return answer;
  }
  MutexLock lock(&mutex_);
  int label;
  if (options_.beta > 0) {
    const double p_second = 1.0 / (1.0 + std::exp(-options_.beta * delta));
    label = std::bernoulli_distribution(p_second)(rng_) ? 1 : 0;
  } else {
    // B-Pref: 1 only when the second score is strictly higher (a tie, or exactly half a turn
    // on a cycle, is "not better").
    const bool half_turn = options_.cyclic_period > 0 && delta == options_.cyclic_period / 2;
    label = delta > 0 && !half_turn ? 1 : 0;
  }
  if (options_.mistake > 0 && std::bernoulli_distribution(options_.mistake)(rng_)) {
    label = 1 - label;
  }
  answer.label = label;
  return answer;
}

}  // namespace ar3l::labeler

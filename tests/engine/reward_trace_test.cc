// The inspector's reward trace: off by default, per-env step bounds, the memory bound on envs,
// and frames that leave with their steps.
#include "services/reward/engine/reward_trace.h"

#include <gtest/gtest.h>

#include <vector>

namespace ar3l::reward {
namespace {

RewardValues Rewards(float dual) {
  RewardValues values;
  values.absolute = dual * 2;
  values.relative = 1;
  values.dual = dual;
  return values;
}

TEST(RewardTraceTest, OffByDefaultKeepsNothing) {
  RewardTrace trace(RewardTraceLimits{}, 4, 4);
  EXPECT_FALSE(trace.enabled());
  std::vector<uint8_t> rgb(48, 7);
  trace.Record("e", "ep", 0, Rewards(0.5f), rgb.data());
  EXPECT_TRUE(trace.Envs().empty());
  EXPECT_FALSE(trace.Steps("e").has_value());
}

TEST(RewardTraceTest, KeepsTheNewestStepsOfEachEnvWithTheirFrames) {
  RewardTraceLimits limits;
  limits.steps_per_env = 3;
  RewardTrace trace(limits, 4, 4);
  for (int step = 0; step < 5; ++step) {
    std::vector<uint8_t> rgb(48, static_cast<uint8_t>(step));
    trace.Record("e", "ep", step, Rewards(0.1f * step), rgb.data());
  }
  trace.Record("f", "ep", 0, Rewards(0), nullptr);
  auto steps = trace.Steps("e");
  ASSERT_TRUE(steps.has_value());
  ASSERT_EQ(steps->size(), 3u);
  EXPECT_EQ(steps->front().index, 2u);
  EXPECT_EQ(steps->back().step, 4u);
  EXPECT_FLOAT_EQ(steps->back().rewards.dual, 0.4f);
  auto frame = trace.Frame("e", 3);
  ASSERT_TRUE(frame.has_value());
  EXPECT_EQ(frame->size(), 48u);
  EXPECT_EQ((*frame)[0], 3);
  EXPECT_FALSE(trace.Frame("e", 1).has_value());  // left the trace
  EXPECT_FALSE(trace.Frame("e", 5).has_value());  // not yet recorded
  EXPECT_FALSE(trace.Frame("f", 0).has_value());  // recorded without a frame
  EXPECT_FALSE(trace.Frame("nope", 0).has_value());
  EXPECT_EQ(trace.Envs().size(), 2u);
}

TEST(RewardTraceTest, TheMemoryBoundLimitsTheEnvsAndKeepsTheActiveOnes) {
  RewardTraceLimits limits;
  limits.steps_per_env = 10;
  limits.max_bytes = 2 * 10 * (48 + 64);  // two envs' worth
  RewardTrace trace(limits, 4, 4);
  EXPECT_EQ(trace.max_envs(), 2u);
  std::vector<uint8_t> rgb(48, 1);
  trace.Record("a", "ep", 0, Rewards(0), rgb.data());
  trace.Record("b", "ep", 0, Rewards(0), rgb.data());
  trace.Record("a", "ep", 1, Rewards(0), rgb.data());
  // b is the least recent but not idle: c is not traced, a and b keep their traces.
  trace.Record("c", "ep", 0, Rewards(0), rgb.data());
  EXPECT_TRUE(trace.Steps("a").has_value());
  EXPECT_TRUE(trace.Steps("b").has_value());
  EXPECT_FALSE(trace.Steps("c").has_value());
  EXPECT_EQ(trace.untraced_steps(), 1u);
  EXPECT_EQ(trace.Envs().size(), 2u);
}

TEST(RewardTraceTest, AnIdleEnvGivesItsPlaceToANewOne) {
  RewardTraceLimits limits;
  limits.steps_per_env = 10;
  limits.max_bytes = 10 * (48 + 64);  // one env's worth
  limits.idle_before_replace = std::chrono::milliseconds(0);
  RewardTrace trace(limits, 4, 4);
  std::vector<uint8_t> rgb(48, 1);
  trace.Record("a", "ep", 0, Rewards(0), rgb.data());
  trace.Record("b", "ep", 0, Rewards(0), rgb.data());
  EXPECT_FALSE(trace.Steps("a").has_value());
  EXPECT_TRUE(trace.Steps("b").has_value());
  EXPECT_EQ(trace.untraced_steps(), 0u);
}

}  // namespace
}  // namespace ar3l::reward

// Every branch and boundary of the relative (symmetric tau) rule, the dual mix, and the
// choice of the frame compared against.
#include "services/reward/dual_rule.h"

#include <gtest/gtest.h>

#include <cmath>

namespace ar3l::reward {
namespace {

PairProbabilities P(float better) { return {1.0f - better, better}; }

constexpr float kTau = 0.52f;

TEST(RelativeRewardTest, PositiveWhenBetterInBothOrders) {
  EXPECT_EQ(RelativeReward(P(0.9f), P(0.1f), kTau), 1.0f);
}

TEST(RelativeRewardTest, NegativeWhenWorseInBothOrders) {
  EXPECT_EQ(RelativeReward(P(0.1f), P(0.9f), kTau), -1.0f);
}

TEST(RelativeRewardTest, ZeroWhenTheTwoOrdersDisagree) {
  EXPECT_EQ(RelativeReward(P(0.9f), P(0.9f), kTau), 0.0f);  // both say "second better"
  EXPECT_EQ(RelativeReward(P(0.1f), P(0.1f), kTau), 0.0f);  // both say "second not better"
}

TEST(RelativeRewardTest, ZeroWhenOneOrderIsUnsure) {
  EXPECT_EQ(RelativeReward(P(0.9f), P(0.5f), kTau), 0.0f);
  EXPECT_EQ(RelativeReward(P(0.5f), P(0.1f), kTau), 0.0f);
  EXPECT_EQ(RelativeReward(P(0.5f), P(0.5f), kTau), 0.0f);
}

TEST(RelativeRewardTest, InequalitiesAreStrictAtTau) {
  // Exactly tau is not "greater than tau", in either condition of either branch.
  const PairProbabilities at_tau{1.0f - kTau, kTau};             // better == tau
  const PairProbabilities not_better_at_tau{kTau, 1.0f - kTau};  // not_better == tau
  EXPECT_EQ(RelativeReward(at_tau, P(0.1f), kTau), 0.0f);
  EXPECT_EQ(RelativeReward(P(0.9f), not_better_at_tau, kTau), 0.0f);
  EXPECT_EQ(RelativeReward(not_better_at_tau, P(0.9f), kTau), 0.0f);
  EXPECT_EQ(RelativeReward(P(0.1f), at_tau, kTau), 0.0f);
  // Just above tau passes.
  const float above = std::nextafter(kTau, 1.0f);
  EXPECT_EQ(RelativeReward({1.0f - above, above}, {above, 1.0f - above}, kTau), 1.0f);
  EXPECT_EQ(RelativeReward({above, 1.0f - above}, {1.0f - above, above}, kTau), -1.0f);
}

TEST(RelativeRewardTest, ThresholdFollowsTau) {
  EXPECT_EQ(RelativeReward(P(0.7f), P(0.3f), 0.6f), 1.0f);
  EXPECT_EQ(RelativeReward(P(0.7f), P(0.3f), 0.75f), 0.0f);
}

TEST(DualRewardTest, MixesWithAlpha) {
  EXPECT_FLOAT_EQ(DualReward(0.4f, 1.0f, 0.5f), 0.7f);
  EXPECT_FLOAT_EQ(DualReward(0.4f, -1.0f, 0.5f), -0.3f);
  EXPECT_FLOAT_EQ(DualReward(0.4f, 1.0f, 1.0f), 0.4f);    // absolute only
  EXPECT_FLOAT_EQ(DualReward(0.4f, -1.0f, 0.0f), -1.0f);  // relative only
  EXPECT_FLOAT_EQ(DualReward(0.4f, 0.0f, 0.25f), 0.1f);
}

TEST(DualRewardTest, StaysInTheUnitInterval) {
  for (float alpha : {0.0f, 0.3f, 0.5f, 1.0f}) {
    for (float absolute : {-1.0f, 0.0f, 1.0f}) {
      for (float relative : {-1.0f, 0.0f, 1.0f}) {
        const float dual = DualReward(absolute, relative, alpha);
        EXPECT_GE(dual, -1.0f);
        EXPECT_LE(dual, 1.0f);
      }
    }
  }
}

TEST(ComparisonStepTest, UsesTheFrameKStepsBack) {
  EXPECT_EQ(ComparisonStep(16, 16), 0u);
  EXPECT_EQ(ComparisonStep(17, 16), 1u);
  EXPECT_EQ(ComparisonStep(100, 16), 84u);
  EXPECT_EQ(ComparisonStep(5, 1), 4u);
}

TEST(ComparisonStepTest, EarlyStepsUseTheEpisodesFirstFrame) {
  for (uint64_t t = 1; t < 16; ++t) EXPECT_EQ(ComparisonStep(t, 16), 0u) << t;
}

TEST(ComparisonStepTest, StepZeroHasNoComparison) {
  EXPECT_FALSE(HasComparison(0));
  EXPECT_TRUE(HasComparison(1));
}

}  // namespace
}  // namespace ar3l::reward

// The k-offset bookkeeping: which earlier frame each step is compared with.
#include "services/reward/engine/env_streams.h"

#include <gtest/gtest.h>

namespace ar3l::reward {
namespace {

// Embeddings of width 1 whose value names the frame, so a reference tells which frame it was.
std::optional<float> Step(EnvStreams& streams, const std::string& env, const std::string& episode,
                          uint64_t step, float frame) {
  auto result = streams.Advance(env, episode, step, &frame);
  EXPECT_TRUE(result.ok()) << result.status().ToString();
  if (!result.ok() || !result->reference.has_value()) return std::nullopt;
  return (*result->reference)[0];
}

TEST(EnvStreamsTest, ComparesWithTheFrameKStepsBack) {
  EnvStreams streams(/*k=*/4, /*embedding_width=*/1);
  EXPECT_EQ(Step(streams, "e", "ep", 0, 100), std::nullopt);  // t = 0: no comparison
  for (uint64_t t = 1; t < 4; ++t) EXPECT_EQ(Step(streams, "e", "ep", t, 100 + t), 100.0f) << t;
  for (uint64_t t = 4; t < 30; ++t) {
    EXPECT_EQ(Step(streams, "e", "ep", t, 100 + t), 100.0f + (t - 4)) << t;
  }
}

TEST(EnvStreamsTest, KEqualsOneComparesConsecutiveFrames) {
  EnvStreams streams(1, 1);
  EXPECT_EQ(Step(streams, "e", "ep", 0, 0), std::nullopt);
  for (uint64_t t = 1; t < 10; ++t) EXPECT_EQ(Step(streams, "e", "ep", t, t), float(t - 1));
}

TEST(EnvStreamsTest, NewEpisodeIdOrStepZeroResets) {
  EnvStreams streams(2, 1);
  Step(streams, "e", "a", 0, 1);
  Step(streams, "e", "a", 1, 2);
  Step(streams, "e", "a", 2, 3);
  EXPECT_EQ(Step(streams, "e", "b", 0, 10), std::nullopt);
  EXPECT_EQ(Step(streams, "e", "b", 1, 11), 10.0f);  // the new episode's first frame
  EXPECT_EQ(Step(streams, "e", "b", 2, 12), 10.0f);
  EXPECT_EQ(Step(streams, "e", "b", 3, 13), 11.0f);
  EXPECT_EQ(Step(streams, "e", "b", 0, 20), std::nullopt);  // same id, step 0: a new episode
  EXPECT_EQ(Step(streams, "e", "b", 1, 21), 20.0f);
}

TEST(EnvStreamsTest, EnvsAreIndependent) {
  EnvStreams streams(1, 1);
  Step(streams, "x", "ep", 0, 1);
  Step(streams, "y", "ep", 0, 50);
  EXPECT_EQ(Step(streams, "x", "ep", 1, 2), 1.0f);
  EXPECT_EQ(Step(streams, "y", "ep", 1, 51), 50.0f);
}

TEST(EnvStreamsTest, GapUsesTheNewestHeldFrameAtOrBeforeTMinusK) {
  EnvStreams streams(3, 1);
  for (uint64_t t = 0; t <= 5; ++t) Step(streams, "e", "ep", t, t);
  // Steps 6..8 never arrive; step 9 wants x_6: the newest held frame at or before 6 is x_5.
  EXPECT_EQ(Step(streams, "e", "ep", 9, 9), 5.0f);
  // A jump far ahead: nothing held at or before t - k is newer than x_9.
  EXPECT_EQ(Step(streams, "e", "ep", 100, 100), 9.0f);
}

TEST(EnvStreamsTest, JoiningMidEpisodeTreatsTheFirstSeenFrameAsFirst) {
  EnvStreams streams(4, 1);
  EXPECT_EQ(Step(streams, "e", "ep", 50, 50), std::nullopt);
  EXPECT_EQ(Step(streams, "e", "ep", 51, 51), 50.0f);
  EXPECT_EQ(Step(streams, "e", "ep", 54, 54), 50.0f);
  EXPECT_EQ(Step(streams, "e", "ep", 55, 55), 51.0f);
}

TEST(EnvStreamsTest, RepeatIsAnsweredAgainAndReplacesTheFrame) {
  EnvStreams streams(2, 1);
  for (uint64_t t = 0; t <= 3; ++t) Step(streams, "e", "ep", t, t);
  EXPECT_EQ(Step(streams, "e", "ep", 3, 33), 1.0f);  // same reference as the first time
  EXPECT_EQ(Step(streams, "e", "ep", 5, 5), 33.0f);  // x_3 is now the retried frame
  EXPECT_EQ(Step(streams, "e", "ep", 0, 7), std::nullopt);
  EXPECT_EQ(Step(streams, "e", "ep", 0, 8), std::nullopt);  // repeat of a first frame
  EXPECT_EQ(Step(streams, "e", "ep", 1, 9), 8.0f);
}

TEST(EnvStreamsTest, GoingBackwardsIsAnError) {
  EnvStreams streams(2, 1);
  for (uint64_t t = 0; t <= 5; ++t) Step(streams, "e", "ep", t, t);
  float frame = 0;
  auto result = streams.Advance("e", "ep", 3, &frame);
  EXPECT_EQ(result.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(result.status().message().find("before its newest step 5"), std::string::npos);
  EXPECT_EQ(Step(streams, "e", "ep", 6, 6), 4.0f);  // the error changed nothing
}

TEST(EnvStreamsTest, LeastRecentlyUsedEnvIsForgottenPastTheCap) {
  EnvStreams streams(1, 1, /*max_envs=*/2);
  Step(streams, "a", "ep", 0, 1);
  Step(streams, "b", "ep", 0, 2);
  Step(streams, "a", "ep", 1, 3);  // a is now the most recent
  Step(streams, "c", "ep", 0, 4);  // evicts b
  EXPECT_EQ(streams.env_count(), 2u);
  EXPECT_EQ(Step(streams, "b", "ep", 1, 5), std::nullopt);  // b starts afresh
  EXPECT_EQ(Step(streams, "b", "ep", 2, 6), 5.0f);
}

}  // namespace
}  // namespace ar3l::reward

namespace ar3l::reward {
namespace {

// The previous frame's absolute score, for the potential-shaped term.
std::optional<float> Previous(EnvStreams& streams, const std::string& episode, uint64_t step,
                              float absolute) {
  float frame = absolute;
  auto result = streams.Advance("e", episode, step, &frame, absolute);
  EXPECT_TRUE(result.ok()) << result.status().ToString();
  return result.ok() ? result->previous_absolute : std::nullopt;
}

TEST(EnvStreamsTest, KeepsThePreviousFramesAbsoluteScore) {
  EnvStreams streams(/*k=*/3, 1);
  EXPECT_EQ(Previous(streams, "ep", 0, 0.1f), std::nullopt);  // first frame: none
  EXPECT_EQ(Previous(streams, "ep", 0, 0.2f), std::nullopt);  // retry of the first frame
  EXPECT_EQ(Previous(streams, "ep", 1, 0.3f), 0.2f);          // the retried score counts
  EXPECT_EQ(Previous(streams, "ep", 2, 0.4f), 0.3f);
  EXPECT_EQ(Previous(streams, "ep", 2, 0.5f), 0.3f);             // a repeat: the same x_prev
  EXPECT_EQ(Previous(streams, "ep", 5, 0.6f), 0.5f);             // a gap: the newest received frame
  EXPECT_EQ(Previous(streams, "other", 6, 0.7f), std::nullopt);  // joined mid-way
  EXPECT_EQ(Previous(streams, "other", 7, 0.8f), 0.7f);
  float frame = 0;
  EXPECT_FALSE(streams.Advance("e", "other", 6, &frame, 0.9f).ok());  // back: changes nothing
  EXPECT_EQ(Previous(streams, "other", 8, 1.0f), 0.8f);
}

}  // namespace
}  // namespace ar3l::reward

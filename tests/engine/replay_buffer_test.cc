#include "services/reward/engine/replay_buffer.h"

#include <gtest/gtest.h>

#include <map>

namespace ar3l::reward {
namespace {

ReplayFrame Frame(const std::string& env, const std::string& episode, uint64_t step,
                  size_t bytes = 100) {
  ReplayFrame frame;
  frame.env_id = env;
  frame.episode_id = episode;
  frame.step = step;
  frame.data.assign(bytes, 'x');
  return frame;
}

constexpr size_t kCost = 100 + ReplayBuffer::kFrameOverheadBytes;

TEST(ReplayBufferTest, EvictsTheOldestEpisodeFirstByCount) {
  ReplayBuffer buffer(/*max_episodes=*/2, /*max_bytes=*/1 << 20);
  buffer.Add(Frame("e", "a", 0));
  buffer.Add(Frame("e", "b", 0));
  buffer.Add(Frame("e", "a", 1));  // a stays the oldest even when written to again
  buffer.Add(Frame("e", "c", 0));
  EXPECT_EQ(buffer.episode_count(), 2u);
  EXPECT_EQ(buffer.frame_count(), 2u);  // a (2 frames) went
  std::mt19937_64 rng(1);
  for (int i = 0; i < 50; ++i) EXPECT_NE(buffer.SampleUniform(rng)->episode_id, "a");
}

TEST(ReplayBufferTest, WritingToAnOldEpisodeEvictsOthersNotIt) {
  ReplayBuffer buffer(2, 1 << 20);
  buffer.Add(Frame("e1", "a", 0));
  buffer.Add(Frame("e2", "b", 0));
  buffer.Add(Frame("e3", "c", 0));  // evicts a
  buffer.Add(Frame("e2", "b", 1));
  EXPECT_EQ(buffer.episode_count(), 2u);
  EXPECT_EQ(buffer.frame_count(), 3u);
}

TEST(ReplayBufferTest, StaysWithinItsByteBudget) {
  ReplayBuffer buffer(1000, 10 * kCost);
  for (int episode = 0; episode < 5; ++episode) {
    for (uint64_t t = 0; t < 4; ++t) {
      buffer.Add(Frame("e", std::to_string(episode), t));
      EXPECT_LE(buffer.bytes(), 10 * kCost);
    }
  }
  EXPECT_EQ(buffer.bytes(), buffer.frame_count() * kCost);
  EXPECT_GE(buffer.frame_count(), 7u);
}

TEST(ReplayBufferTest, OneEpisodeLargerThanTheBudgetKeepsItsNewestFrames) {
  ReplayBuffer buffer(10, 3 * kCost);
  for (uint64_t t = 0; t < 20; ++t) buffer.Add(Frame("e", "long", t));
  EXPECT_EQ(buffer.frame_count(), 3u);
  std::mt19937_64 rng(2);
  for (int i = 0; i < 30; ++i) EXPECT_GE(buffer.SampleUniform(rng)->step, 17u);
}

TEST(ReplayBufferTest, SamplingIsUniformOverPositionsNotEpisodes) {
  ReplayBuffer buffer(10, 1 << 24);
  for (uint64_t t = 0; t < 90; ++t) buffer.Add(Frame("e", "long", t));
  for (uint64_t t = 0; t < 10; ++t) buffer.Add(Frame("e", "short", t));
  std::mt19937_64 rng(3);
  std::map<std::string, int> hits;
  for (int i = 0; i < 20000; ++i) ++hits[buffer.SampleUniform(rng)->episode_id];
  EXPECT_NEAR(hits["short"] / 20000.0, 0.10, 0.015);
}

TEST(ReplayBufferTest, EmptyBufferSamplesNothing) {
  ReplayBuffer buffer(1, 1000);
  std::mt19937_64 rng(4);
  EXPECT_EQ(buffer.SampleUniform(rng), nullptr);
}

TEST(StepScheduleTest, CarriesTheRemainder) {
  StepSchedule schedule(50);
  uint64_t due = 0;
  for (int i = 0; i < 1000; ++i) due += schedule.AddSteps(1);
  EXPECT_EQ(due, 50u);
  EXPECT_EQ(schedule.AddSteps(19), 0u);
  EXPECT_EQ(schedule.AddSteps(1), 1u);
  EXPECT_EQ(StepSchedule(50).AddSteps(4000), 200u);
  EXPECT_EQ(StepSchedule(0).AddSteps(4000), 0u);
}

}  // namespace
}  // namespace ar3l::reward

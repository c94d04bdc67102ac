// The compute pool: every task once, on several threads, errors surfaced, concurrent callers
// kept apart; and the models give the same answers with and without it.
#include "services/reward/compute_pool.h"

#include <gtest/gtest.h>
#include <pthread.h>
#include <sched.h>

#include <atomic>
#include <chrono>
#include <mutex>
#include <random>
#include <set>
#include <stdexcept>
#include <string>
#include <thread>

#include "services/reward/reward_models.h"
#include "services/reward/trainer.h"
#include "tests/support/synthetic_frames.h"

namespace ar3l::reward {
namespace {

TEST(ComputePoolTest, EveryTaskRunsOnceAndTheHelpersTakePart) {
  ComputePool pool(3);
  EXPECT_EQ(pool.threads(), 3);
  std::vector<std::atomic<int>> runs(12);
  std::mutex mutex;
  std::set<std::thread::id> threads;
  pool.Run(12, [&](int i) {
    runs[i].fetch_add(1);
    std::this_thread::sleep_for(std::chrono::milliseconds(5));  // long enough to share out
    std::lock_guard<std::mutex> lock(mutex);
    threads.insert(std::this_thread::get_id());
  });
  for (const auto& r : runs) EXPECT_EQ(r.load(), 1);
  EXPECT_GE(threads.size(), 2u);
}

// What a task's thread is called, as top and perf show it.
std::string ThisThreadName() {
  char name[16] = {};
  pthread_getname_np(pthread_self(), name, sizeof name);
  return name;
}

TEST(ComputePoolTest, HelpersAreNamedForTopAndPerf) {
  ComputePool pool(2);
  std::mutex mutex;
  std::set<std::string> names;
  pool.Run(8, [&](int) {
    std::this_thread::sleep_for(std::chrono::milliseconds(5));  // long enough to share out
    std::lock_guard<std::mutex> lock(mutex);
    names.insert(ThisThreadName());
  });
  EXPECT_EQ(names.count("ar3l-compute"), 1u);
  EXPECT_EQ(names.size(), 2u);  // the caller keeps its own name
}

TEST(ComputePoolTest, AThrownErrorComesBackAfterTheOtherTasksFinish) {
  ComputePool pool(2);
  std::atomic<int> finished{0};
  EXPECT_THROW(pool.Run(6,
                        [&](int i) {
                          if (i == 2) throw std::runtime_error("task 2 failed");
                          std::this_thread::sleep_for(std::chrono::milliseconds(2));
                          finished.fetch_add(1);
                        }),
               std::runtime_error);
  EXPECT_EQ(finished.load(), 5);
  std::atomic<int> after{0};  // the pool still works
  pool.Run(3, [&](int) { after.fetch_add(1); });
  EXPECT_EQ(after.load(), 3);
}

TEST(ComputePoolTest, ConcurrentCallersEachRunTheirOwnTasks) {
  ComputePool pool(2);
  constexpr int kCallers = 4, kTasks = 40;
  std::vector<std::vector<std::atomic<int>>> runs(kCallers);
  for (auto& r : runs) r = std::vector<std::atomic<int>>(kTasks);
  std::vector<std::thread> callers;
  for (int c = 0; c < kCallers; ++c) {
    callers.emplace_back([&, c] {
      for (int round = 0; round < 5; ++round) pool.Run(kTasks, [&](int i) { runs[c][i]++; });
    });
  }
  for (auto& t : callers) t.join();
  for (const auto& caller : runs) {
    for (const auto& r : caller) EXPECT_EQ(r.load(), 5);
  }
}

TEST(ComputePoolTest, NullPoolRunsInOrderOnTheCaller) {
  std::vector<int> order;
  RunTasks(nullptr, 4, [&](int i) { order.push_back(i); });
  EXPECT_EQ(order, (std::vector<int>{0, 1, 2, 3}));
}

TEST(ComputePoolTest, StartedTasksRunWhileTheCallerDoesSomethingElse) {
  ComputePool pool(2);
  std::vector<std::atomic<int>> runs(6);
  std::atomic<int> finished{0};
  std::mutex mutex;
  std::set<std::thread::id> threads;
  auto started = pool.Start(6, [&](int i) {
    runs[i].fetch_add(1);
    {
      std::lock_guard<std::mutex> lock(mutex);
      threads.insert(std::this_thread::get_id());
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
    finished.fetch_add(1);
  });
  // The helper works on them before the caller joins in.
  for (int i = 0; i < 200 && finished.load() == 0; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  EXPECT_GE(finished.load(), 1);
  EXPECT_TRUE(started->HelpOnce() || finished.load() + 1 >= 6);  // one on this thread, if left
  started->Help();
  EXPECT_FALSE(started->HelpOnce());  // every task claimed
  started->Wait();
  EXPECT_TRUE(started->Finished());
  EXPECT_EQ(finished.load(), 6);
  for (const auto& r : runs) EXPECT_EQ(r.load(), 1);
  EXPECT_EQ(threads.size(), 2u);
}

TEST(ComputePoolTest, StartedTasksRethrowOnWaitAndFinishBeforeTheHandleGoes) {
  ComputePool pool(2);
  auto failing = pool.Start(4, [](int i) {
    if (i == 1) throw std::runtime_error("task 1 failed");
  });
  EXPECT_THROW(failing->Wait(), std::runtime_error);
  std::atomic<int> finished{0};
  {
    auto unwaited = pool.Start(4, [&](int) {
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
      finished.fetch_add(1);
    });
  }  // destroyed unwaited: waits (the caller takes part), so nothing outlives the handle
  EXPECT_EQ(finished.load(), 4);
}

std::vector<float> Frames(int count) {
  std::vector<float> frames;
  for (int i = 0; i < count; ++i) {
    const auto f = ar3l::testing::ToModelInput(ar3l::testing::RenderBar(i / 9.0, 84, i), 84, 84);
    frames.insert(frames.end(), f.begin(), f.end());
  }
  return frames;
}

TEST(ComputePoolTest, EncodeGivesTheSameAnswersOnThePool) {
  ComputePool pool(2);
  auto models = RewardModels::Create(ModelConfig{});
  ASSERT_TRUE(models.ok());
  const auto frames = Frames(9);
  auto alone = (*models)->Encode(frames.data(), 9);
  auto pooled = (*models)->Encode(frames.data(), 9, &pool);
  ASSERT_TRUE(alone.ok() && pooled.ok());
  EXPECT_EQ(alone->absolute, pooled->absolute);
  EXPECT_EQ(alone->embeddings, pooled->embeddings);
}

TEST(ComputePoolTest, EncodeInStepsGivesTheSameAnswers) {
  ComputePool pool(2);
  auto models = RewardModels::Create(ModelConfig{});
  ASSERT_TRUE(models.ok());
  const auto frames = Frames(9);
  auto whole = (*models)->Encode(frames.data(), 9, &pool);
  ASSERT_TRUE(whole.ok());
  for (ComputePool* p : {static_cast<ComputePool*>(nullptr), &pool}) {
    auto pass = (*models)->StartEncode(frames.data(), 9, p);
    ASSERT_TRUE(pass.ok()) << pass.status().ToString();
    EXPECT_TRUE((*pass)->HelpOnce());  // 6 members: one at least is left for this thread
    auto stepped = (*pass)->Finish();
    ASSERT_TRUE(stepped.ok()) << stepped.status().ToString();
    EXPECT_TRUE((*pass)->Finished());
    EXPECT_EQ(stepped->absolute, whole->absolute);
    EXPECT_EQ(stepped->embeddings, whole->embeddings);
  }
  auto none = (*models)->StartEncode(frames.data(), 0, &pool);
  ASSERT_TRUE(none.ok());
  auto empty = (*none)->Finish();
  ASSERT_TRUE(empty.ok());
  EXPECT_EQ(empty->count, 0);
  EXPECT_EQ((*models)->StartEncode(nullptr, 2, &pool).status().code(),
            StatusCode::kInvalidArgument);
}

TEST(ComputePoolTest, TrainingOnThePoolGivesTheSameModels) {
  ComputePool pool(2);
  std::vector<std::string> metrics;
  std::vector<std::vector<float>> embeddings;
  const auto frames = Frames(2);
  for (ComputePool* p : {static_cast<ComputePool*>(nullptr), &pool}) {
    ModelConfig config;
    config.seed = 11;
    config.batch_size = 8;
    auto trainer = PreferenceTrainer::Create(config);
    ASSERT_TRUE(trainer.ok());
    std::mt19937 rng(2);
    for (int i = 0; i < 24; ++i) {
      const double a = (rng() % 100) / 100.0, b = (rng() % 100) / 100.0;
      const auto fa = ar3l::testing::ToModelInput(ar3l::testing::RenderBar(a, 84, i), 84, 84);
      const auto fb = ar3l::testing::ToModelInput(ar3l::testing::RenderBar(b, 84, i + 50), 84, 84);
      ASSERT_TRUE((*trainer)->AddPair(fa.data(), fb.data(), b > a ? 1 : 0).ok());
    }
    auto m = (*trainer)->Train(3, p);
    ASSERT_TRUE(m.ok()) << m.status().ToString();
    metrics.push_back(m->ToJson());
    auto encoded = (*trainer)->Snapshot()->Encode(frames.data(), 2);
    ASSERT_TRUE(encoded.ok());
    embeddings.push_back(encoded->embeddings);
    embeddings.back().insert(embeddings.back().end(), encoded->absolute.begin(),
                             encoded->absolute.end());
  }
  EXPECT_EQ(metrics[0], metrics[1]);
  EXPECT_EQ(embeddings[0], embeddings[1]);
}

// Background jobs run on the background threads alone, under SCHED_IDLE, and those threads
// never take a normal job: a live pass is never run at idle priority, a relabel never at
// normal priority.
TEST(ComputePoolTest, BackgroundJobsStayOnTheBackgroundThreads) {
  ComputePool pool(2, /*background_threads=*/2);
  EXPECT_EQ(pool.background_threads(), 2);
  std::mutex mutex;
  std::set<std::thread::id> background_ids, normal_ids;
  std::set<int> background_policies;
  const std::thread::id caller = std::this_thread::get_id();
  auto started = pool.Start(
      8,
      [&](int) {
        std::this_thread::sleep_for(std::chrono::milliseconds(2));
        std::lock_guard<std::mutex> lock(mutex);
        background_ids.insert(std::this_thread::get_id());
        background_policies.insert(sched_getscheduler(0));
      },
      ComputePool::Priority::kBackground);
  EXPECT_FALSE(started->HelpOnce());  // the caller does not take part
  pool.Run(8, [&](int) {
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
    std::lock_guard<std::mutex> lock(mutex);
    normal_ids.insert(std::this_thread::get_id());
  });
  started->Wait();
  EXPECT_EQ(background_ids.count(caller), 0u);
  EXPECT_EQ(background_ids.size(), 2u);
  for (const auto& id : normal_ids) EXPECT_EQ(background_ids.count(id), 0u);
  EXPECT_EQ(background_policies, std::set<int>{SCHED_IDLE});
}

// Without background threads a background job still runs: the caller and the helpers.
TEST(ComputePoolTest, BackgroundJobsRunWithoutBackgroundThreadsToo) {
  ComputePool pool(2);
  std::atomic<int> runs{0};
  auto started = pool.Start(
      6, [&](int) { runs.fetch_add(1); }, ComputePool::Priority::kBackground);
  started->Help();
  started->Wait();
  EXPECT_EQ(runs.load(), 6);
}

}  // namespace
}  // namespace ar3l::reward

// The batcher alone, with fake passes: merging up to the frame cap, completion in Schedule
// order, the overlap of consecutive passes, and the inline path before Start and after Stop.
#include "services/reward/engine/inference_batcher.h"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

namespace ar3l::reward {
namespace {

struct FakeTask : InferenceBatcher::Task {
  explicit FakeTask(size_t frames, int id) : frames(frames), id(id) {}
  size_t size() const override { return frames; }
  size_t frames;
  int id;
  int pass = -1;  // written when its pass completes
};

// Records what the batcher does with its passes, in order.
struct Recorder {
  std::mutex mu;
  std::vector<std::string> events;
  int passes = 0;
  void Add(std::string event) {
    std::lock_guard<std::mutex> lock(mu);
    events.push_back(std::move(event));
  }
  std::vector<std::string> Events() {
    std::lock_guard<std::mutex> lock(mu);
    return events;
  }
};

class FakePass : public InferenceBatcher::Pass {
 public:
  FakePass(Recorder* recorder, const std::vector<InferenceBatcher::Task*>& tasks, int pieces)
      : recorder_(recorder), tasks_(tasks), pieces_(pieces) {
    {
      std::lock_guard<std::mutex> lock(recorder_->mu);
      number_ = recorder_->passes++;
    }
    std::string ids;
    for (auto* t : tasks_) ids += std::to_string(static_cast<FakeTask*>(t)->id);
    recorder_->Add("start " + std::to_string(number_) + ":" + ids);
  }
  bool HelpOnce() override {
    if (done_ == pieces_) return false;
    ++done_;
    return true;
  }
  bool PoolWorkDone() const override { return done_ == pieces_; }
  void Complete() override {
    EXPECT_TRUE(PoolWorkDone()) << "a pass completed before its work was done";
    for (auto* t : tasks_) static_cast<FakeTask*>(t)->pass = number_;
    recorder_->Add("complete " + std::to_string(number_));
  }

 private:
  Recorder* const recorder_;
  const std::vector<InferenceBatcher::Task*> tasks_;
  const int pieces_;
  int done_ = 0;
  int number_ = 0;
};

TEST(InferenceBatcherTest, BeforeStartAndAfterStopPassesRunOnTheCaller) {
  Recorder recorder;
  InferenceBatcher batcher(256, [&](const std::vector<InferenceBatcher::Task*>& tasks) {
    return std::make_unique<FakePass>(&recorder, tasks, 2);
  });
  FakeTask before(3, 1);
  batcher.Schedule(&before);
  EXPECT_EQ(before.pass, 0);  // completed before Schedule returned
  before.WaitUntilCompleted();
  batcher.Start("test-batcher");
  batcher.Stop();
  FakeTask after(3, 2);
  batcher.Schedule(&after);
  EXPECT_EQ(after.pass, 1);
  EXPECT_EQ(recorder.Events(),
            (std::vector<std::string>{"start 0:1", "complete 0", "start 1:2", "complete 1"}));
}

// Holds the batcher's first pass back until everything is queued.
struct Gate {
  std::atomic<bool> open{false};
  std::atomic<bool> first{true};
  std::atomic<bool> reached{false};  // the first pass is being started
  void WaitIfFirst() {
    if (!first.exchange(false)) return;
    reached = true;
    while (!open) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
};

TEST(InferenceBatcherTest, MergesWhatIsQueuedUpToTheCapAndCompletesInOrder) {
  Recorder recorder;
  Gate gate;
  InferenceBatcher batcher(10, [&](const std::vector<InferenceBatcher::Task*>& tasks) {
    gate.WaitIfFirst();
    return std::make_unique<FakePass>(&recorder, tasks, 3);
  });
  batcher.Start("test-batcher");
  std::vector<std::unique_ptr<FakeTask>> tasks;
  for (int i = 0; i < 5; ++i) tasks.push_back(std::make_unique<FakeTask>(4, i));
  tasks.push_back(std::make_unique<FakeTask>(12, 5));  // over the cap: a pass of its own
  tasks.push_back(std::make_unique<FakeTask>(4, 6));
  batcher.Schedule(tasks[0].get());
  while (!gate.reached) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  for (size_t i = 1; i < tasks.size(); ++i) batcher.Schedule(tasks[i].get());
  gate.open = true;
  for (auto& t : tasks) t->WaitUntilCompleted();
  batcher.Stop();
  // The thread took task 0 alone, then found the rest queued: passes of
  // 4 + 4 frames up to the cap of 10, in Schedule order, completed in order.
  EXPECT_EQ(recorder.Events(),
            (std::vector<std::string>{"start 0:0", "start 1:12", "complete 0", "start 2:34",
                                      "complete 1", "start 3:5", "complete 2", "start 4:6",
                                      "complete 3", "complete 4"}));
  const std::vector<int> passes = {0, 1, 1, 2, 2, 3, 4};
  for (size_t i = 0; i < tasks.size(); ++i) EXPECT_EQ(tasks[i]->pass, passes[i]) << i;
}

TEST(InferenceBatcherTest, StopCompletesWhatIsQueued) {
  Recorder recorder;
  Gate gate;
  InferenceBatcher batcher(1, [&](const std::vector<InferenceBatcher::Task*>& tasks) {
    gate.WaitIfFirst();
    return std::make_unique<FakePass>(&recorder, tasks, 1);
  });
  batcher.Start("test-batcher");
  FakeTask a(1, 1), b(1, 2), c(1, 3);
  batcher.Schedule(&a);
  batcher.Schedule(&b);
  batcher.Schedule(&c);
  std::thread stopper([&] { batcher.Stop(); });
  gate.open = true;
  stopper.join();  // returns once the thread has completed all three
  EXPECT_EQ(a.pass, 0);
  EXPECT_EQ(b.pass, 1);
  EXPECT_EQ(c.pass, 2);
}

}  // namespace
}  // namespace ar3l::reward

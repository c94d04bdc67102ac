// A session's current models: an immutable RewardModels snapshot. Readers (inference, relabel,
// export) load it atomically and keep their reference as long as they need it; the trainer
// publishes the next one by swapping the pointer, so a reader never waits for training and an
// old snapshot is freed when its last reader lets go. Thread-safe.
#pragma once

#include <atomic>
#include <memory>

#include "services/reward/reward_models.h"

namespace ar3l::reward {

class ModelSnapshot {
 public:
  // The newest published snapshot; null only before the first Publish.
  std::shared_ptr<const RewardModels> Load() const { return std::atomic_load(&models_); }
  // Readers switch to `models` at their next Load.
  void Publish(std::shared_ptr<const RewardModels> models) {
    std::atomic_store(&models_, std::move(models));
  }

 private:
  std::shared_ptr<const RewardModels> models_;  // read and swapped with std::atomic_* only
};

}  // namespace ar3l::reward

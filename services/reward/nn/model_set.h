// Both ensembles of one session, as LibTorch modules. Internal to services/reward: the rest of
// the code sees RewardModels and PreferenceTrainer, which keep LibTorch out of their headers.
#pragma once

#include "services/reward/model_config.h"
#include "services/reward/nn/reward_nets.h"

namespace ar3l::reward::nn {

struct ModelSet {
  ModelConfig config;
  AbsoluteEnsemble absolute;
  RelativeEnsemble relative;

  // Fresh ensembles, every member initialised from its own seed derived from config.seed.
  explicit ModelSet(const ModelConfig& model_config);
  void SetTraining(bool training);
};

}  // namespace ar3l::reward::nn

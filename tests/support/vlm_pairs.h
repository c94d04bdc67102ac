// The paper's labelled pairs (../shared/datasets/vlm-pairs/<task>/): <label>/<id>0.png is
// Image 1, <label>/<id>1.png Image 2, label 1 when Image 2 is better.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "common/status.h"

namespace ar3l::testing {

struct VlmPairFiles {
  std::string first, second;
  int label = 0;
};

// Every pair of one task directory, label 0 first, then by id.
std::vector<VlmPairFiles> VlmPairsOfTask(const std::filesystem::path& task_dir);

// A PNG file as the model sees it: [3, height, width] floats in [0, 1] through the production
// image path (PrepareFrame).
StatusOr<std::vector<float>> LoadModelInput(const std::string& path, int width, int height);

}  // namespace ar3l::testing

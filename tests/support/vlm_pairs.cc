#include "tests/support/vlm_pairs.h"

#include <algorithm>
#include <fstream>
#include <iterator>

#include "common/image.h"

namespace ar3l::testing {

namespace fs = std::filesystem;

std::vector<VlmPairFiles> VlmPairsOfTask(const fs::path& task_dir) {
  std::vector<VlmPairFiles> pairs;
  for (int label : {0, 1}) {
    const fs::path dir = task_dir / std::to_string(label);
    std::vector<std::string> ids;
    for (const auto& entry : fs::directory_iterator(dir)) {
      const std::string name = entry.path().stem().string();
      if (entry.path().extension() == ".png" && name.back() == '0') {
        ids.push_back(name.substr(0, name.size() - 1));
      }
    }
    std::sort(ids.begin(), ids.end());
    for (const auto& id : ids) {
      pairs.push_back({(dir / (id + "0.png")).string(), (dir / (id + "1.png")).string(), label});
    }
  }
  return pairs;
}

StatusOr<std::vector<float>> LoadModelInput(const std::string& path, int width, int height) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFoundError(path + ": cannot be opened");
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  std::vector<float> out(3ull * width * height);
  const ImageView view{ImageEncoding::kPng, reinterpret_cast<const uint8_t*>(bytes.data()),
                       bytes.size(), 0, 0};
  const Status status = PrepareFrame(view, DecodeLimits{}, width, height, out.data());
  if (!status.ok()) return Status(status.code(), path + ": " + status.message());
  return out;
}

}  // namespace ar3l::testing

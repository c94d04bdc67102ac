// The paper's Figure 1 as a measurement: for each task with a successful demo, fresh reward
// models are trained in-process on 80 of the task's 100 labelled pairs (split fixed by the
// seed), and the bench reports
//   * held-out accuracy of both models on the other 20 pairs (RewardModels::Evaluate), and
//   * the Spearman rank correlation between the time step and the cumulative relative reward
//     along the demo's frames, the reward computed with the product's rule (dual_rule.h:
//     frame t against ComparisonStep(t, k), the symmetric tau check on P forward/backward),
//     for k = 1 (consecutive frames) and k = 16 (the product's default: frame t < 16 is
//     compared with frame 0, later ones with t - 16); and for several tau;
//   * the Spearman correlation of the absolute score itself with time (its cumulative sum
//     would be monotone whenever the score keeps one sign, which says nothing).
// Each training variant (ModelConfig's relative_* options) runs on the same splits and seeds.
//
//   build/bench/calibration_bench [--shared DIR] [--seeds 3] [--updates 500]
//       [--tasks CartPole-v1,...] [--variants baseline,swap,...] [--out FILE.jsonl]
//       [--dump-demos DIR]   (only writes the cropped demo frames as PNGs)
//
// Reads ../shared/datasets (vlm-pairs and demos); exits 0 with a message when it is absent.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <numeric>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "bench/gif_frames.h"
#include "common/image.h"
#include "services/reward/compute_pool.h"
#include "services/reward/dual_rule.h"
#include "services/reward/reward_models.h"
#include "services/reward/trainer.h"

namespace ar3l::reward {
namespace {

namespace fs = std::filesystem;
constexpr int kSide = 84;
constexpr int kFrameFloats = 3 * kSide * kSide;

struct Task {
  std::string name, demo;
  int crop_rows;  // the environment frame is the top rows of each GIF frame
};
const std::vector<Task> kTasks = {{"CartPole-v1", "cartpole.gif", 200},
                                  {"milk_cow", "milk_cow.gif", 160},
                                  {"softgym_PassWater", "pass_water.gif", 720},
                                  {"softgym_RopeFlattenEasy", "straighten_rope.gif", 720}};

struct Variant {
  std::string name;
  bool swap = false;
  int shift = 0;
  double equal = 0;
};
const std::vector<Variant> kVariants = {
    {"baseline"},
    {"swap", true},
    {"shift4", false, 4},
    {"equal10", false, 0, 0.1},
    {"equal25", false, 0, 0.25},
    {"equal50", false, 0, 0.5},
    {"swap+equal25", true, 0, 0.25},
    {"shift4+equal25", false, 4, 0.25},
    {"swap+shift4+equal25", true, 4, 0.25},
};

struct Pair {
  std::vector<float> first, second;
  int label;
};

[[noreturn]] void Die(const std::string& why) {
  std::fprintf(stderr, "calibration_bench: %s\n", why.c_str());
  std::exit(1);
}

std::vector<float> LoadPng(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  std::vector<float> out(kFrameFloats);
  const ImageView view{ImageEncoding::kPng, reinterpret_cast<const uint8_t*>(bytes.data()),
                       bytes.size(), 0, 0};
  const Status status = PrepareFrame(view, DecodeLimits{}, kSide, kSide, out.data());
  if (!status.ok()) Die(path.string() + ": " + status.ToString());
  return out;
}

// <label>/<id>0.png is Image 1, <id>1.png Image 2; sorted by label then id (as
// tests/reward/learning_test.cc), so a seed's shuffle gives the same split everywhere.
std::vector<Pair> LoadPairs(const fs::path& task_dir) {
  std::vector<Pair> pairs;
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
      pairs.push_back({LoadPng(dir / (id + "0.png")), LoadPng(dir / (id + "1.png")), label});
    }
  }
  return pairs;
}

// The demo's frames, cropped to the environment frame and resized to the model input:
// [frames, 3, 84, 84].
std::vector<float> LoadDemo(const fs::path& gif, int crop_rows, int* count,
                            const std::string& dump_dir) {
  std::string error;
  const std::vector<bench::GifFrame> frames = bench::ReadGifFrames(gif.string(), &error);
  if (frames.empty()) Die(error);
  std::vector<float> out(frames.size() * kFrameFloats);
  for (size_t i = 0; i < frames.size(); ++i) {
    const bench::GifFrame& f = frames[i];
    const cv::Mat full(f.height, f.width, CV_8UC3, const_cast<uint8_t*>(f.rgb.data()));
    const cv::Mat top = full.rowRange(0, std::min(crop_rows, f.height)).clone();
    if (!dump_dir.empty()) {  // the cropped frames as PNG, to check the decoding by eye
      cv::Mat bgr;
      cv::cvtColor(top, bgr, cv::COLOR_RGB2BGR);
      char name[64];
      std::snprintf(name, sizeof name, "%s_%03zu.png", gif.stem().c_str(), i);
      cv::imwrite((fs::path(dump_dir) / name).string(), bgr);
    }
    const Status status = RgbToChwFloat(top, kSide, kSide, out.data() + i * kFrameFloats);
    if (!status.ok()) Die(gif.string() + ": " + status.ToString());
  }
  *count = static_cast<int>(frames.size());
  return out;
}

// Average ranks (ties share the mean rank), then Pearson on the ranks.
std::vector<double> Ranks(const std::vector<double>& v) {
  std::vector<size_t> order(v.size());
  std::iota(order.begin(), order.end(), 0);
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return v[a] < v[b]; });
  std::vector<double> ranks(v.size());
  for (size_t i = 0; i < order.size();) {
    size_t j = i;
    while (j + 1 < order.size() && v[order[j + 1]] == v[order[i]]) ++j;
    for (size_t m = i; m <= j; ++m) ranks[order[m]] = 0.5 * double(i + j);
    i = j + 1;
  }
  return ranks;
}

double Spearman(const std::vector<double>& x, const std::vector<double>& y) {
  const std::vector<double> rx = Ranks(x), ry = Ranks(y);
  const double n = double(rx.size());
  const double mx = std::accumulate(rx.begin(), rx.end(), 0.0) / n;
  const double my = std::accumulate(ry.begin(), ry.end(), 0.0) / n;
  double sxy = 0, sxx = 0, syy = 0;
  for (size_t i = 0; i < rx.size(); ++i) {
    sxy += (rx[i] - mx) * (ry[i] - my);
    sxx += (rx[i] - mx) * (rx[i] - mx);
    syy += (ry[i] - my) * (ry[i] - my);
  }
  // A flat curve (every reward 0, as a demo without visible progress should give) has no rank
  // order: NaN, printed "flat" (null in the JSON).
  return (sxx > 0 && syy > 0) ? sxy / std::sqrt(sxx * syy) : std::nan("");
}

struct DemoScore {
  double rho = 0;  // Spearman(t, cumulative relative reward)
  int plus = 0, minus = 0, zero = 0;
  double forward = 0, backward = 0;  // means of P(later better) and Q(earlier not better)
};

// The cumulative relative reward along the demo under the product's rule.
DemoScore ScoreDemo(const RewardModels& models, const EncodedFrames& encoded, int count, uint32_t k,
                    float tau) {
  std::vector<int> earlier, later;
  for (int t = 1; t < count; ++t) {
    earlier.push_back(static_cast<int>(ComparisonStep(t, k)));
    later.push_back(t);
  }
  const int width = encoded.embedding_width;
  std::vector<float> a(earlier.size() * width), b(later.size() * width);
  for (size_t i = 0; i < earlier.size(); ++i) {
    std::copy_n(encoded.embedding(earlier[i]), width, a.data() + i * width);
    std::copy_n(encoded.embedding(later[i]), width, b.data() + i * width);
  }
  auto compared = models.Compare(a.data(), b.data(), static_cast<int>(earlier.size()));
  if (!compared.ok()) Die(compared.status().ToString());
  DemoScore score;
  std::vector<double> time{0}, cumulative{0};
  double total = 0;
  for (size_t i = 0; i < compared->size(); ++i) {
    const float r = RelativeReward((*compared)[i].forward, (*compared)[i].backward, tau);
    (r > 0 ? score.plus : r < 0 ? score.minus : score.zero) += 1;
    score.forward += (*compared)[i].forward.better / double(compared->size());
    score.backward += (*compared)[i].backward.not_better / double(compared->size());
    total += r;
    time.push_back(double(later[i]));
    cumulative.push_back(total);
  }
  score.rho = Spearman(time, cumulative);
  return score;
}

std::string JsonNumber(double v) {
  if (std::isnan(v)) return "null";
  char text[32];
  std::snprintf(text, sizeof text, "%.4f", v);
  return text;
}

std::vector<std::string> Split(const std::string& text) {
  std::vector<std::string> out;
  std::stringstream in(text);
  for (std::string item; std::getline(in, item, ',');) {
    if (!item.empty()) out.push_back(item);
  }
  return out;
}

int Main(int argc, char** argv) {
  fs::path shared = AR3L_SHARED_DIR;
  int seeds = 3, updates = 500;
  std::vector<std::string> task_names, variant_names;
  std::string out_path, dump_dir;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) Die(arg + " needs a value");
      return argv[++i];
    };
    if (arg == "--shared")
      shared = value();
    else if (arg == "--seeds")
      seeds = std::stoi(value());
    else if (arg == "--updates")
      updates = std::stoi(value());
    else if (arg == "--tasks")
      task_names = Split(value());
    else if (arg == "--variants")
      variant_names = Split(value());
    else if (arg == "--out")
      out_path = value();
    else if (arg == "--dump-demos")
      dump_dir = value();
    else
      Die("unknown argument " + arg + " (see the comment at the top of calibration_bench.cc)");
  }
  const fs::path datasets = shared / "datasets";
  if (!fs::exists(datasets / "vlm-pairs") || !fs::exists(datasets / "demos")) {
    std::printf("calibration_bench: skipped: %s not found (set up ../shared beside the checkout)\n",
                datasets.string().c_str());
    return 0;
  }
  std::vector<Task> tasks;
  for (const Task& t : kTasks) {
    if (task_names.empty() || std::count(task_names.begin(), task_names.end(), t.name)) {
      tasks.push_back(t);
    }
  }
  std::vector<Variant> variants;
  for (const Variant& v : kVariants) {
    if (variant_names.empty() || std::count(variant_names.begin(), variant_names.end(), v.name)) {
      variants.push_back(v);
    }
  }
  if (tasks.empty() || variants.empty()) Die("no task or no variant selected");
  // Serving's layout: LibTorch single-threaded per call, the ensemble members over a pool.
  ConfigureComputeThreads(1);
  const int threads = std::max(1, std::min(2, int(std::thread::hardware_concurrency())));
  ComputePool pool(threads);
  std::FILE* out = out_path.empty() ? nullptr : std::fopen(out_path.c_str(), "w");
  if (!out_path.empty() && out == nullptr) Die("cannot write " + out_path);
  const std::vector<uint32_t> ks = {1, 16};
  const std::vector<float> taus = {0.52f, 0.6f, 0.7f, 0.8f, 0.9f};
  std::printf("updates %d, batch 32, ensemble 3, cnn 84x84; rho = Spearman(t, cumulative r_rel)\n",
              updates);
  std::printf(
      "rho_kK[@tau] +/-: Spearman(t, cumulative r_rel) at k = K (tau 0.52 unless given),\n"
      "then the counts of +1 and -1 rewards along the demo\n");
  std::printf("%-24s %-20s %4s %7s %7s %12s %12s %12s %12s %8s\n", "task", "variant", "seed",
              "acc_abs", "acc_rel", "rho_k1", "rho_k16", "rho_k1@.7", "rho_k16@.7", "rho_abs");
  for (const Task& task : tasks) {
    std::vector<Pair> all = LoadPairs(datasets / "vlm-pairs" / task.name);
    if (all.size() != 100)
      Die(task.name + ": expected 100 pairs, found " + std::to_string(all.size()));
    int demo_count = 0;
    const std::vector<float> demo =
        LoadDemo(datasets / "demos" / task.demo, task.crop_rows, &demo_count, dump_dir);
    if (!dump_dir.empty()) {
      std::printf("%s: %d frames written to %s\n", task.demo.c_str(), demo_count, dump_dir.c_str());
      continue;
    }
    for (int seed = 1; seed <= seeds; ++seed) {
      std::vector<size_t> order(all.size());
      std::iota(order.begin(), order.end(), 0);
      std::shuffle(order.begin(), order.end(), std::mt19937(1000 + seed));
      std::vector<float> held_first, held_second;
      std::vector<int> held_labels;
      for (size_t i = 80; i < order.size(); ++i) {
        const Pair& p = all[order[i]];
        held_first.insert(held_first.end(), p.first.begin(), p.first.end());
        held_second.insert(held_second.end(), p.second.begin(), p.second.end());
        held_labels.push_back(p.label);
      }
      for (const Variant& variant : variants) {
        ModelConfig config;  // the product's defaults: cnn, 84x84, ensemble 3, batch 32
        config.seed = seed;
        config.relative_swap_orders = variant.swap;
        config.relative_shift_pixels = variant.shift;
        config.relative_equal_fraction = variant.equal;
        auto trainer = PreferenceTrainer::Create(config);
        if (!trainer.ok()) Die(trainer.status().ToString());
        for (size_t i = 0; i < 80; ++i) {
          const Pair& p = all[order[i]];
          const Status added = (*trainer)->AddPair(p.first.data(), p.second.data(), p.label);
          if (!added.ok()) Die(added.ToString());
        }
        const auto start = std::chrono::steady_clock::now();
        auto metrics = (*trainer)->Train(updates, &pool);
        if (!metrics.ok()) Die(metrics.status().ToString());
        const double seconds =
            std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        auto models = (*trainer)->Snapshot();
        auto accuracy = models->Evaluate(held_first.data(), held_second.data(), held_labels.data(),
                                         int(held_labels.size()));
        if (!accuracy.ok()) Die(accuracy.status().ToString());
        auto encoded = models->Encode(demo.data(), demo_count, &pool);
        if (!encoded.ok()) Die(encoded.status().ToString());
        std::vector<double> time(demo_count), absolute(demo_count);
        for (int t = 0; t < demo_count; ++t) {
          time[t] = t;
          absolute[t] = encoded->absolute[t];
        }
        const double rho_absolute = Spearman(time, absolute);
        std::map<std::pair<uint32_t, float>, DemoScore> scores;
        for (uint32_t k : ks) {
          for (float tau : taus)
            scores[{k, tau}] = ScoreDemo(*models, *encoded, demo_count, k, tau);
        }
        auto rho = [&](uint32_t k, float tau) {
          const DemoScore& s = scores[{k, tau}];
          char text[48];
          if (std::isnan(s.rho)) {
            std::snprintf(text, sizeof text, "flat");
          } else {
            std::snprintf(text, sizeof text, "%.2f", s.rho);
          }
          return std::string(text) + " " + std::to_string(s.plus) + "/" + std::to_string(s.minus);
        };
        std::printf("%-24s %-20s %4d %7.2f %7.2f %12s %12s %12s %12s %8.2f  (%.0f s)\n",
                    task.name.c_str(), variant.name.c_str(), seed, accuracy->absolute,
                    accuracy->relative, rho(1, 0.52f).c_str(), rho(16, 0.52f).c_str(),
                    rho(1, 0.7f).c_str(), rho(16, 0.7f).c_str(), rho_absolute, seconds);
        std::fflush(stdout);
        if (out != nullptr) {
          std::fprintf(out,
                       "{\"task\":\"%s\",\"variant\":\"%s\",\"seed\":%d,\"updates\":%d,"
                       "\"demo_frames\":%d,\"train_seconds\":%.1f,\"accuracy_absolute\":%.4f,"
                       "\"accuracy_relative\":%.4f,\"train_accuracy_relative\":%.4f,"
                       "\"rho_absolute\":%s,\"relative\":[",
                       task.name.c_str(), variant.name.c_str(), seed, updates, demo_count, seconds,
                       accuracy->absolute, accuracy->relative, metrics->relative_accuracy,
                       JsonNumber(rho_absolute).c_str());
          bool first = true;
          for (const auto& [key, s] : scores) {
            std::fprintf(out,
                         "%s{\"k\":%u,\"tau\":%.2f,\"rho\":%s,\"plus\":%d,\"minus\":%d,"
                         "\"zero\":%d,\"p_forward\":%.3f,\"q_not_better\":%.3f}",
                         first ? "" : ",", key.first, key.second, JsonNumber(s.rho).c_str(), s.plus,
                         s.minus, s.zero, s.forward, s.backward);
            first = false;
          }
          std::fprintf(out, "]}\n");
          std::fflush(out);
        }
      }
    }
  }
  if (out != nullptr) std::fclose(out);
  return 0;
}

}  // namespace
}  // namespace ar3l::reward

int main(int argc, char** argv) { return ar3l::reward::Main(argc, argv); }

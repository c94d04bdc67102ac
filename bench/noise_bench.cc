// Accuracy under label noise: fresh reward models trained in-process on pairs with a known
// ground truth (bars of known length, tests/support/synthetic_frames.h; label 1 when the
// second bar is longer), a share --noise of the training labels flipped (exactly that share,
// chosen per seed), and both models' held-out accuracy on clean labels after every
// --eval-every updates, with the label-noise filter off and on (ModelConfig::
// noise_filter_quantile), for each seed, noisy and clean. Also how many of the pairs the filter
// flags at the end were flipped. One line per (seed, labels, filter) and a JSON summary.
//
//   noise_bench [--seeds 1,2,3] [--labels 500] [--held-out 400] [--updates 800]
//               [--eval-every 200] [--input 48] [--noise 0.2] [--quantile 0.2]
//               [--warmup 100] [--lr 3e-4] [--json out.json]
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "services/reward/reward_models.h"
#include "services/reward/trainer.h"
#include "tests/support/synthetic_frames.h"

namespace {

using ar3l::reward::ModelConfig;
using ar3l::reward::PairAccuracy;
using ar3l::reward::PreferenceTrainer;

struct Options {
  std::vector<uint64_t> seeds = {1, 2, 3};
  int labels = 500;
  int held_out = 400;
  int updates = 800;
  int eval_every = 200;
  int input = 48;
  double noise = 0.2;
  double quantile = 0.2;
  int warmup = 100;
  double lr = 3e-4;
  std::string json;
};

struct PairSet {
  std::vector<float> first, second;
  std::vector<int> labels;    // what the teacher said (possibly flipped)
  std::vector<bool> flipped;  // whether labels[i] is wrong
};

// `count` bar pairs from `seed`; lengths at least 0.03 apart (near-identical pairs are not
// queried), label 1 when the second bar is longer.
PairSet BarPairs(int count, int input, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> quality(0.0, 1.0);
  PairSet pairs;
  while (static_cast<int>(pairs.labels.size()) < count) {
    const double a = quality(rng), b = quality(rng);
    if (std::abs(a - b) < 0.03) continue;
    const auto fa =
        ar3l::testing::ToModelInput(ar3l::testing::RenderBar(a, 96, rng()), input, input);
    const auto fb =
        ar3l::testing::ToModelInput(ar3l::testing::RenderBar(b, 96, rng()), input, input);
    pairs.first.insert(pairs.first.end(), fa.begin(), fa.end());
    pairs.second.insert(pairs.second.end(), fb.begin(), fb.end());
    pairs.labels.push_back(b > a ? 1 : 0);
    pairs.flipped.push_back(false);
  }
  return pairs;
}

// Flips exactly round(share * size) labels, chosen by `seed`.
void FlipLabels(PairSet& pairs, double share, unsigned seed) {
  std::vector<size_t> order(pairs.labels.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::shuffle(order.begin(), order.end(), std::mt19937(seed));
  const size_t flips = static_cast<size_t>(std::lround(share * order.size()));
  for (size_t j = 0; j < flips; ++j) {
    pairs.labels[order[j]] = 1 - pairs.labels[order[j]];
    pairs.flipped[order[j]] = true;
  }
}

struct Point {
  int updates;
  double absolute, relative;
};

struct Run {
  uint64_t seed;
  bool noisy, filter;
  std::vector<Point> curve;
  int flagged_absolute = 0, flagged_absolute_flipped = 0;
  int flagged_relative = 0, flagged_relative_flipped = 0;
  double seconds = 0;
};

Run TrainOne(const Options& o, uint64_t seed, bool noisy, bool filter, const PairSet& train,
             const PairSet& held_out) {
  ModelConfig config;
  config.input_width = config.input_height = o.input;
  config.ensemble_size = 3;
  config.batch_size = 32;
  config.learning_rate = o.lr;
  config.seed = seed;
  if (filter) {
    config.noise_filter_quantile = o.quantile;
    config.noise_filter_warmup_updates = o.warmup;
  }
  auto trainer = PreferenceTrainer::Create(config);
  if (!trainer.ok()) {
    std::fprintf(stderr, "noise_bench: %s\n", trainer.status().ToString().c_str());
    std::exit(1);
  }
  const size_t n = (*trainer)->frame_floats();
  for (size_t i = 0; i < train.labels.size(); ++i) {
    auto status = (*trainer)->AddPair(&train.first[i * n], &train.second[i * n], train.labels[i]);
    if (!status.ok()) {
      std::fprintf(stderr, "noise_bench: %s\n", status.ToString().c_str());
      std::exit(1);
    }
  }
  Run run{seed, noisy, filter, {}};
  const auto start = std::chrono::steady_clock::now();
  for (int done = 0; done < o.updates;) {
    const int step = std::min(o.eval_every, o.updates - done);
    auto metrics = (*trainer)->Train(step);
    if (!metrics.ok()) {
      std::fprintf(stderr, "noise_bench: %s\n", metrics.status().ToString().c_str());
      std::exit(1);
    }
    done += step;
    auto models = (*trainer)->Snapshot();
    auto accuracy =
        models->Evaluate(held_out.first.data(), held_out.second.data(), held_out.labels.data(),
                         static_cast<int>(held_out.labels.size()));
    if (!accuracy.ok()) {
      std::fprintf(stderr, "noise_bench: %s\n", accuracy.status().ToString().c_str());
      std::exit(1);
    }
    run.curve.push_back({done, accuracy->absolute, accuracy->relative});
  }
  run.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  for (size_t i = 0; i < train.labels.size(); ++i) {
    if ((*trainer)->noise_flagged(i, true)) {
      ++run.flagged_absolute;
      run.flagged_absolute_flipped += train.flipped[i];
    }
    if ((*trainer)->noise_flagged(i, false)) {
      ++run.flagged_relative;
      run.flagged_relative_flipped += train.flipped[i];
    }
  }
  return run;
}

std::vector<uint64_t> ParseSeeds(const std::string& text) {
  std::vector<uint64_t> seeds;
  std::stringstream in(text);
  std::string item;
  while (std::getline(in, item, ',')) seeds.push_back(std::stoull(item));
  return seeds;
}

Options Parse(int argc, char** argv) {
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string flag = argv[i];
    if (i + 1 >= argc) {
      std::fprintf(stderr, "noise_bench: %s needs a value\n", flag.c_str());
      std::exit(2);
    }
    const std::string value = argv[++i];
    if (flag == "--seeds")
      o.seeds = ParseSeeds(value);
    else if (flag == "--labels")
      o.labels = std::stoi(value);
    else if (flag == "--held-out")
      o.held_out = std::stoi(value);
    else if (flag == "--updates")
      o.updates = std::stoi(value);
    else if (flag == "--eval-every")
      o.eval_every = std::stoi(value);
    else if (flag == "--input")
      o.input = std::stoi(value);
    else if (flag == "--noise")
      o.noise = std::stod(value);
    else if (flag == "--quantile")
      o.quantile = std::stod(value);
    else if (flag == "--warmup")
      o.warmup = std::stoi(value);
    else if (flag == "--lr")
      o.lr = std::stod(value);
    else if (flag == "--json")
      o.json = value;
    else {
      std::fprintf(stderr, "noise_bench: unknown flag %s\n", flag.c_str());
      std::exit(2);
    }
  }
  if (o.eval_every < 1 || o.updates < 1 || o.labels < 1 || o.held_out < 1) {
    std::fprintf(stderr, "noise_bench: counts must be positive\n");
    std::exit(2);
  }
  return o;
}

}  // namespace

int main(int argc, char** argv) {
  const Options o = Parse(argc, argv);
  ar3l::reward::ConfigureComputeThreads(static_cast<int>(std::thread::hardware_concurrency()));
  std::printf(
      "noise_bench: bars, %d training labels (%.0f%% flipped in the noisy case), %d clean "
      "held-out pairs, input %dx%d, ensemble 3, batch 32, lr %g, %d updates; filter quantile "
      "%.2f after %d warm-up updates\n",
      o.labels, 100 * o.noise, o.held_out, o.input, o.input, o.lr, o.updates, o.quantile, o.warmup);
  std::printf("%-5s %-6s %-6s %-36s %-10s %-14s %-14s %s\n", "seed", "labels", "filter",
              "held-out accuracy abs/rel per eval", "", "flagged abs", "flagged rel", "seconds");
  std::vector<Run> runs;
  for (uint64_t seed : o.seeds) {
    const PairSet held_out = BarPairs(o.held_out, o.input, 1000003u * unsigned(seed) + 2);
    const PairSet clean = BarPairs(o.labels, o.input, 1000003u * unsigned(seed) + 1);
    PairSet noisy = clean;
    FlipLabels(noisy, o.noise, 7919u * unsigned(seed) + 5);
    for (bool is_noisy : {false, true}) {
      for (bool filter : {false, true}) {
        Run run = TrainOne(o, seed, is_noisy, filter, is_noisy ? noisy : clean, held_out);
        std::string curve;
        for (const Point& p : run.curve) {
          char cell[64];
          std::snprintf(cell, sizeof cell, "%s%d:%.3f/%.3f", curve.empty() ? "" : " ", p.updates,
                        p.absolute, p.relative);
          curve += cell;
        }
        std::printf("%-5llu %-6s %-6s %-47s %3d (%3d flip) %3d (%3d flip) %.0f\n",
                    static_cast<unsigned long long>(seed), is_noisy ? "noisy" : "clean",
                    filter ? "on" : "off", curve.c_str(), run.flagged_absolute,
                    run.flagged_absolute_flipped, run.flagged_relative,
                    run.flagged_relative_flipped, run.seconds);
        std::fflush(stdout);
        runs.push_back(run);
      }
    }
  }
  // Means of the final accuracies over seeds.
  std::printf("\nmean final held-out accuracy over %zu seeds (absolute / relative):\n",
              o.seeds.size());
  for (bool is_noisy : {false, true}) {
    for (bool filter : {false, true}) {
      double a = 0, r = 0;
      int k = 0;
      for (const Run& run : runs) {
        if (run.noisy != is_noisy || run.filter != filter) continue;
        a += run.curve.back().absolute;
        r += run.curve.back().relative;
        ++k;
      }
      std::printf("  %-5s filter %-3s  %.3f / %.3f\n", is_noisy ? "noisy" : "clean",
                  filter ? "on" : "off", a / k, r / k);
    }
  }
  if (!o.json.empty()) {
    std::ofstream out(o.json);
    out << "{\"labels\":" << o.labels << ",\"held_out\":" << o.held_out
        << ",\"updates\":" << o.updates << ",\"input\":" << o.input << ",\"noise\":" << o.noise
        << ",\"quantile\":" << o.quantile << ",\"warmup\":" << o.warmup << ",\"runs\":[";
    for (size_t i = 0; i < runs.size(); ++i) {
      const Run& r = runs[i];
      out << (i ? "," : "") << "{\"seed\":" << r.seed << ",\"noisy\":" << r.noisy
          << ",\"filter\":" << r.filter << ",\"flagged_absolute\":" << r.flagged_absolute
          << ",\"flagged_absolute_flipped\":" << r.flagged_absolute_flipped
          << ",\"flagged_relative\":" << r.flagged_relative
          << ",\"flagged_relative_flipped\":" << r.flagged_relative_flipped << ",\"curve\":[";
      for (size_t j = 0; j < r.curve.size(); ++j) {
        out << (j ? "," : "") << "{\"updates\":" << r.curve[j].updates
            << ",\"absolute\":" << r.curve[j].absolute << ",\"relative\":" << r.curve[j].relative
            << "}";
      }
      out << "]}";
    }
    out << "]}\n";
  }
  return 0;
}

// Restart cost of a session with many labels: a real server process on a database holding
// one session with --labels inline labels (84 x 84 PNGs of noise, which do not compress:
// 20k labels make a ~880 MB database, as in the report that found 10.8 s and 1.2 GB RSS),
// restarted --restarts times. Figures: seconds from exec to serving, RSS when serving and
// the peak, and the time per training update there against a session of 600 labels whose
// frames all fit the training frame cache (the price of reading frames when drawn).
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <string>
#include <vector>

#include "bench/flat_json.h"
#include "bench/subprocess.h"
#include "clients/cpp/reward_client.h"
#include "storage/database.h"

namespace {

using Clock = std::chrono::steady_clock;
namespace fs = std::filesystem;

std::vector<std::string> NoisePngs(int count, int side) {
  std::mt19937 rng(7);
  std::vector<std::string> pngs;
  for (int i = 0; i < count; ++i) {
    cv::Mat image(side, side, CV_8UC3);
    for (int p = 0; p < side * side * 3; ++p) image.data[p] = static_cast<uint8_t>(rng());
    std::vector<uint8_t> bytes;
    cv::imencode(".png", image, bytes);
    pngs.emplace_back(bytes.begin(), bytes.end());
  }
  return pngs;
}

bool AddLabels(const std::string& db_path, const std::string& session, int labels) {
  auto db = ar3l::storage::Database::Open(db_path);
  if (!db.ok()) return false;
  const std::vector<std::string> pngs = NoisePngs(256, 84);
  std::mt19937 rng(11);
  for (int done = 0; done < labels;) {
    std::vector<ar3l::storage::InlineLabel> batch;
    for (; done < labels && batch.size() < 500; ++done) {
      ar3l::storage::InlineLabel label;
      label.session_id = session;
      for (auto* frame : {&label.first, &label.second}) {
        frame->env_id = "e";
        frame->episode_id = "p";
        frame->step = done;
        frame->encoding = ar3l::storage::ImageEncoding::kPng;
        frame->width = frame->height = 84;
        frame->data = pngs[rng() % pngs.size()];
      }
      label.record.label = static_cast<int>(rng() % 2);
      label.record.source_backend = "bench";
      batch.push_back(std::move(label));
    }
    auto outcomes = (*db)->labels().InsertInlineBatch(batch, 0);
    if (!outcomes.ok()) {
      std::fprintf(stderr, "insert: %s\n", outcomes.status().ToString().c_str());
      return false;
    }
  }
  return true;
}

std::vector<std::string> ServerArgs(const std::string& binary, const std::string& db) {
  return {binary, "--listen",    "127.0.0.1:0", "--db", db, "--metrics-listen",
          "off",  "--port-file", "{port_file}"};
}

// Milliseconds per update of Train(updates) on `session`.
double TrainMsPerUpdate(const ar3l::client::RewardClient& client, const std::string& session,
                        int updates) {
  for (int n : {1, updates}) {  // the first: warm-up (first passes, allocator)
    const auto start = Clock::now();
    auto trained = client.Train(session, n);
    if (!trained.ok()) {
      std::fprintf(stderr, "restore_bench: Train(%s): %s\n", session.c_str(),
                   trained.error().ToString().c_str());
      return 0;
    }
    if (n == 1) continue;
    return std::chrono::duration<double, std::milli>(Clock::now() - start).count() / updates;
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  std::string flat_json, server_binary = AR3L_REWARD_SERVER_PATH;
  int labels = 20000, restarts = 3, updates = 20;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg.rfind("--flat_json=", 0) == 0) flat_json = arg.substr(12);
    if (arg.rfind("--server=", 0) == 0) server_binary = arg.substr(9);
    if (arg.rfind("--labels=", 0) == 0) labels = std::stoi(arg.substr(9));
    if (arg.rfind("--restarts=", 0) == 0) restarts = std::stoi(arg.substr(11));
    if (arg.rfind("--updates=", 0) == 0) updates = std::stoi(arg.substr(10));
  }
  const fs::path dir =
      fs::temp_directory_path() / ("ar3l-bench-restore-db-" + std::to_string(getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  const std::string db = (dir / "ar3l.db").string();
  {
    ar3l::bench::Subprocess server("restore-create", ServerArgs(server_binary, db));
    if (!server.ok()) return 1;
    auto client = ar3l::client::RewardClient::Connect(server.address());
    if (!client.ok()) return 1;
    ar3l::v1::SessionConfig config;
    config.set_goal("the agent reaches the goal");
    if (!client->CreateSession("big", config).ok() || !client->CreateSession("small", config).ok())
      return 1;
  }
  // The same two sessions without labels: exec, LibTorch's start-up, building the models,
  // the port-file poll. The difference is what the labels cost.
  double unlabelled_seconds = 1e9, unlabelled_rss = 0;
  for (int r = 0; r < restarts; ++r) {
    const auto start = Clock::now();
    ar3l::bench::Subprocess server("restore-unlabelled", ServerArgs(server_binary, db));
    if (!server.ok()) return 1;
    unlabelled_seconds =
        std::min(unlabelled_seconds, std::chrono::duration<double>(Clock::now() - start).count());
    unlabelled_rss = std::max(unlabelled_rss, server.StatusMiB("VmRSS:"));
  }
  const auto fill_start = Clock::now();
  if (!AddLabels(db, "big", labels) || !AddLabels(db, "small", 600)) return 1;
  std::fprintf(stderr, "restore_bench: %d labels stored in %.1f s, database %.0f MiB\n", labels,
               std::chrono::duration<double>(Clock::now() - fill_start).count(),
               fs::file_size(db) / 1048576.0);

  std::map<std::string, double> figures;
  const std::string suffix = "_" + std::to_string(labels / 1000) + "k_labels";
  double best_seconds = 1e9, worst_rss = 0, worst_peak = 0, big_ms = 0, small_ms = 0;
  for (int r = 0; r < restarts; ++r) {
    const auto start = Clock::now();
    ar3l::bench::Subprocess server("restore", ServerArgs(server_binary, db));
    if (!server.ok()) return 1;
    const double seconds = std::chrono::duration<double>(Clock::now() - start).count();
    best_seconds = std::min(best_seconds, seconds);
    worst_rss = std::max(worst_rss, server.StatusMiB("VmRSS:"));
    worst_peak = std::max(worst_peak, server.StatusMiB("VmHWM:"));
    std::fprintf(stderr, "restore_bench: restart %d: %.2f s, RSS %.0f MiB (peak %.0f)\n", r + 1,
                 seconds, server.StatusMiB("VmRSS:"), server.StatusMiB("VmHWM:"));
    if (r == restarts - 1) {  // training once, after the restarts were measured
      auto client = ar3l::client::RewardClient::Connect(server.address());
      if (!client.ok()) return 1;
      small_ms = TrainMsPerUpdate(*client, "small", updates);
      big_ms = TrainMsPerUpdate(*client, "big", updates);
      figures["restore_rss_mib_after_training" + suffix] = server.StatusMiB("VmRSS:");
    }
  }
  // The restart time includes exec, LibTorch's start-up and the port-file poll (100 ms steps).
  figures["restore_seconds" + suffix] = best_seconds;
  figures["restore_seconds_no_labels"] = unlabelled_seconds;
  figures["restore_rss_mib_no_labels"] = unlabelled_rss;
  figures["restore_rss_mib" + suffix] = worst_rss;
  figures["restore_peak_rss_mib" + suffix] = worst_peak;
  figures["train_ms_per_update_600_labels"] = small_ms;
  figures["train_ms_per_update" + suffix] = big_ms;
  if (small_ms > 0) figures["train_update" + suffix + "_over_600_labels"] = big_ms / small_ms;
  for (const auto& [name, value] : figures) std::printf("%-48s %10.3f\n", name.c_str(), value);
  ar3l::bench::WriteFlatJson(flat_json, figures);
  if (std::getenv("AR3L_BENCH_KEEP") == nullptr) fs::remove_all(dir);
  return 0;
}

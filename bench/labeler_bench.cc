// The labeler's throughput against a slow VLM: the fake VLM server answering every request in
// 300 ms, a real reward server holding 1000+ distinct pending queries, and `ar3l-labeler serve`
// with 32 pairs in flight pulling them. Reports sustained labels/s (the ideal is 32 / 0.3 s =
// 106.7) and the labeler's CPU time per query. Writes a flat JSON object with --flat_json=FILE.
#include <grpcpp/grpcpp.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <random>
#include <string>
#include <thread>

#include "ar3l/v1/labeler_service.grpc.pb.h"
#include "bench/flat_json.h"
#include "bench/subprocess.h"
#include "clients/cpp/observation.h"
#include "clients/cpp/reward_client.h"

namespace {

using Clock = std::chrono::steady_clock;
constexpr int kInFlight = 32;
constexpr int kLatencyMs = 300;
constexpr int kQueries = 1800;
constexpr int kWarmup = 64;    // labels before the measurement window opens
constexpr int kMeasured = 1600;  // labels in the window (50 rounds of 32)
constexpr char kKeyEnv[] = "AR3L_BENCH_VLM_KEY";

[[noreturn]] void Fail(const std::string& message) {
  std::fprintf(stderr, "labeler_bench: %s\n", message.c_str());
  std::exit(1);
}

// Distinct frames (noise over a gradient): every sampled pair is new, so the response cache
// never answers and every query costs a VLM call. PNG of 128x128 noise is ~49 KB, the size of
// a typical rendered frame.
ar3l::v1::Image NoiseFrame(std::mt19937& rng, int side) {
  std::string pixels(size_t(side) * side * 3, '\0');
  std::uniform_int_distribution<int> noise(0, 255);
  for (size_t i = 0; i < pixels.size(); ++i) pixels[i] = static_cast<char>(noise(rng));
  return ar3l::client::RawRgb8Image(reinterpret_cast<const uint8_t*>(pixels.data()), side, side);
}

ar3l::v1::LabelerStats Stats(ar3l::v1::LabelerService::Stub& stub) {
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
  ar3l::v1::LabelerStats stats;
  if (!stub.GetLabelerStats(&context, {}, &stats).ok()) return {};
  return stats;
}

}  // namespace

int main(int argc, char** argv) {
  std::string flat_json;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg.rfind("--flat_json=", 0) == 0) flat_json = arg.substr(12);
  }
  setenv(kKeyEnv, "bench-key-not-secret", 1);
  ar3l::bench::Subprocess fake(
      "fake-vlm", {"/usr/bin/python3", AR3L_FAKE_VLM_SCRIPT, "--port", "0", "--port-file",
                   "{port_file}", "--api-key", "bench-key-not-secret", "--config",
                   "{\"latency_ms\":" + std::to_string(kLatencyMs) + "}"});
  ar3l::bench::Subprocess reward(
      "reward", {AR3L_REWARD_SERVER_PATH, "--listen", "127.0.0.1:0", "--port-file", "{port_file}",
                 "--db", "{dir}/reward.db", "--metrics-listen", "off"});
  if (!fake.ok() || !reward.ok()) Fail("servers did not start");

  auto client = ar3l::client::RewardClient::Connect(reward.address());
  if (!client.ok()) Fail(client.error().ToString());
  ar3l::v1::SessionConfig config;
  config.set_goal("Keep moving clockwise around the ring.");
  config.set_pairs_per_1000_steps(1000);  // one query per step
  config.set_updates_per_1000_steps(0);   // no training: the reward server stays quiet
  auto session = client->CreateSession("bench", config);
  if (!session.ok()) Fail(session.error().ToString());
  std::mt19937 rng(1);
  for (int step = 0; step < kQueries + 1; step += 16) {
    std::vector<ar3l::v1::Observation> batch;
    for (int i = 0; i < 16; ++i) {
      batch.push_back(ar3l::client::ObservationBuilder("env").Episode("episode").Step(step + i)
                          .Frame(NoiseFrame(rng, 128))
                          .Build());
    }
    auto rewarded = client->ComputeRewards("bench", batch);
    if (!rewarded.ok()) Fail(rewarded.error().ToString());
  }
  for (int i = 0; i < 600; ++i) {
    auto stats = client->GetStats("bench");
    if (stats.ok() && stats->counters().queries_pending() >= kWarmup + kMeasured + kInFlight) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }

  ar3l::bench::Subprocess labeler(
      "labeler", {AR3L_LABELER_PATH, "serve", "--reward-server", reward.address(), "--backend",
                  "gemini", "--model", "gemini-2.0-flash", "--base-url",
                  "http://" + fake.address(), "--api-key-env", kKeyEnv, "--in-flight",
                  std::to_string(kInFlight), "--db", "{dir}/labeler.db", "--listen",
                  "127.0.0.1:0", "--port-file", "{port_file}", "--lease-wait-ms", "200"});
  if (!labeler.ok()) Fail("labeler did not start");
  auto stub = ar3l::v1::LabelerService::NewStub(
      grpc::CreateChannel(labeler.address(), grpc::InsecureChannelCredentials()));

  // Time, CPU and counters read together once at least `labels` labels are in. The sampler
  // draws from the replay buffer, so a few pairs repeat and the response cache answers them:
  // the rate counts only labels the VLM answered (cache misses).
  auto wait_for = [&](uint64_t labels, Clock::time_point* at, double* cpu) {
    const auto deadline = Clock::now() + std::chrono::seconds(120);
    ar3l::v1::LabelerStats seen;
    while ((seen = Stats(*stub)).labels_accepted() < labels) {
      if (Clock::now() > deadline) Fail("labels stopped arriving");
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    *at = Clock::now();
    *cpu = labeler.CpuSeconds();
    return seen;
  };
  Clock::time_point start, end;
  double cpu_start = 0, cpu_end = 0;
  const ar3l::v1::LabelerStats first = wait_for(kWarmup, &start, &cpu_start);
  const ar3l::v1::LabelerStats last = wait_for(kWarmup + kMeasured, &end, &cpu_end);
  const double seconds = std::chrono::duration<double>(end - start).count();
  const double labels = static_cast<double>(last.cache_misses() - first.cache_misses());
  const double all_labels = static_cast<double>(last.labels_accepted() - first.labels_accepted());
  const double ideal = kInFlight / (kLatencyMs / 1000.0);

  std::map<std::string, double> figures;
  figures["labeler_labels_per_s_32_inflight_300ms"] = labels / seconds;
  figures["labeler_labels_per_s_ideal_32_inflight_300ms"] = ideal;
  figures["labeler_labels_per_s_over_ideal"] = labels / seconds / ideal;
  figures["labeler_cpu_ms_per_query"] = (cpu_end - cpu_start) * 1000.0 / all_labels;
  figures["labeler_cache_hit_fraction"] = 1.0 - labels / all_labels;
  figures["labeler_rss_mib"] = labeler.StatusMiB("VmRSS:");
  for (const auto& [name, value] : figures) std::printf("%-48s %10.3f\n", name.c_str(), value);
  ar3l::bench::WriteFlatJson(flat_json, figures);
  return 0;
}

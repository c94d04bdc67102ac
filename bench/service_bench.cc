// End-to-end figures of the reward service over loopback: a real ar3l-reward-server process,
// the C++ client's streams. Frames/s for 1 and 4 streams x 16 envs (raw RGB 84x84, PNG
// 200x200) with one synchronous Step per request, and the raw 84x84 cases again with
// --pipeline-depth (2) requests in flight per stream (Send/Receive, *_pipelined); single-env
// step latency (p50/p99); the server's RSS after a 100k-step run; RelabelRewards of 100k
// frames and the single-env latency while relabels run.
// Writes a flat JSON object (name -> number) with --flat_json=FILE; --only=SUBSTRING[,...] runs
// just the figures whose names contain one of them (e.g. --only=4x16_raw84); --server-arg=FLAG
// (repeated) passes more flags to the server (bench/inspector_load.py turns the inspector on with
// it).
#include <malloc.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <deque>
#include <filesystem>
#include <fstream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <thread>

#include "bench/flat_json.h"
#include "bench/subprocess.h"
#include "clients/cpp/observation.h"
#include "clients/cpp/reward_client.h"
#include "tests/support/synthetic_frames.h"

namespace {

using ar3l::client::ObservationBuilder;
using Clock = std::chrono::steady_clock;

// The server binary on a free port with a fresh database; SIGTERM on destruction.
class Server : public ar3l::bench::Subprocess {
 public:
  Server(const std::string& binary, int compute_threads,
         const std::vector<std::string>& extra_args = {})
      : Subprocess("service", Args(binary, compute_threads, extra_args)) {}
  double RssMiB(const char* field) const { return StatusMiB(field); }

 private:
  static std::vector<std::string> Args(const std::string& binary, int compute_threads,
                                       const std::vector<std::string>& extra_args) {
    std::vector<std::string> args = {binary,
                                     "--listen",
                                     "127.0.0.1:0",
                                     "--port-file",
                                     "{port_file}",
                                     "--db",
                                     "{dir}/bench.db",
                                     "--metrics-listen",
                                     "off",
                                     "--compute-threads",
                                     std::to_string(compute_threads)};
    args.insert(args.end(), extra_args.begin(), extra_args.end());
    return args;
  }

 public:
};

// 12 RingWorld positions as raw RGB8 at `side` or as PNG files.
std::vector<ar3l::v1::Image> Frames(int side, bool png) {
  std::vector<ar3l::v1::Image> frames;
  for (int p = 0; p < ar3l::testing::kRingPositions; ++p) {
    const cv::Mat rgb = ar3l::testing::RenderRingWorld(p, side);
    if (png) {
      cv::Mat bgr;
      cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
      std::vector<uchar> bytes;
      cv::imencode(".png", bgr, bytes);
      frames.push_back(ar3l::client::EncodedImage(std::string(bytes.begin(), bytes.end())));
    } else {
      frames.push_back(ar3l::client::RawRgb8Image(rgb.data, side, side));
    }
  }
  return frames;
}

std::string NewSession(const ar3l::client::RewardClient& client) {
  ar3l::v1::SessionConfig config;
  config.set_goal("Keep moving clockwise around the ring.");
  auto session = client.CreateSession("", config);
  if (!session.ok()) {
    std::fprintf(stderr, "CreateSession: %s\n", session.error().ToString().c_str());
    std::exit(1);
  }
  return session->id();
}

// `streams` threads, each stepping `envs` envs through its own stream until `steps` steps
// each or `seconds` pass. Returns frames/s; per-step latencies go to `latencies_ms`.
double Drive(const ar3l::client::RewardClient& client, const std::string& session, int streams,
             int envs, const std::vector<ar3l::v1::Image>& frames, int steps, double seconds,
             std::vector<double>* latencies_ms = nullptr, int in_flight = 1) {
  std::atomic<uint64_t> frames_done{0};
  std::atomic<bool> failed{false};
  std::vector<std::vector<double>> latencies(streams);
  const auto start = Clock::now();
  const auto stop_at = start + std::chrono::duration<double>(seconds);
  std::vector<std::thread> threads;
  for (int s = 0; s < streams; ++s) {
    threads.emplace_back([&, s] {
      auto stream = client.OpenStream(session);
      std::deque<Clock::time_point> sent;  // of the requests in flight, oldest first
      auto receive = [&] {
        auto result = stream.Receive();
        if (!result.ok() || !result->ok()) return false;
        latencies[s].push_back(
            std::chrono::duration<double, std::milli>(Clock::now() - sent.front()).count());
        sent.pop_front();
        frames_done += envs;
        return true;
      };
      for (int t = 0; t < steps && Clock::now() < stop_at; ++t) {
        std::vector<ar3l::v1::Observation> batch;
        for (int e = 0; e < envs; ++e) {
          batch.push_back(ObservationBuilder("s" + std::to_string(s) + "e" + std::to_string(e))
                              .Episode("0")
                              .Step(t)
                              .Frame(frames[(t + e) % frames.size()])
                              .Build());
        }
        sent.push_back(Clock::now());
        if (!stream.Send(std::move(batch)).ok()) {
          failed = true;
          return;
        }
        if (static_cast<int>(sent.size()) >= in_flight && !receive()) {
          failed = true;
          return;
        }
      }
      while (!sent.empty()) {
        if (!receive()) {
          failed = true;
          return;
        }
      }
      (void)stream.Close();
    });
  }
  for (auto& thread : threads) thread.join();
  const double elapsed = std::chrono::duration<double>(Clock::now() - start).count();
  if (failed) std::fprintf(stderr, "a stream failed\n");
  if (latencies_ms) {
    for (auto& l : latencies) latencies_ms->insert(latencies_ms->end(), l.begin(), l.end());
  }
  return frames_done / elapsed;
}

double Percentile(std::vector<double> values, double q) {
  if (values.empty()) return 0;
  std::sort(values.begin(), values.end());
  return values[std::min(values.size() - 1, static_cast<size_t>(q * values.size()))];
}

}  // namespace

int main(int argc, char** argv) {
  std::string flat_json, server_binary = AR3L_REWARD_SERVER_PATH;
  std::string only;  // --only=SUBSTRING: just the figures whose names contain it
  double seconds = 8;
  int depth = 2;              // requests in flight per stream in the *_pipelined figures
  int compute_threads = 0;    // the server's --compute-threads (0: every core)
  size_t per_message = 1024;  // observations per RelabelRewards message
  std::vector<std::string> server_args;  // --server-arg=X (repeated): more server flags
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg.rfind("--flat_json=", 0) == 0) flat_json = arg.substr(12);
    if (arg.rfind("--seconds=", 0) == 0) seconds = std::stod(arg.substr(10));
    if (arg.rfind("--server=", 0) == 0) server_binary = arg.substr(9);
    if (arg.rfind("--pipeline-depth=", 0) == 0) depth = std::stoi(arg.substr(17));
    if (arg.rfind("--only=", 0) == 0) only = arg.substr(7);
    if (arg.rfind("--compute-threads=", 0) == 0) compute_threads = std::stoi(arg.substr(18));
    if (arg.rfind("--relabel-per-message=", 0) == 0) per_message = std::stoul(arg.substr(22));
    if (arg.rfind("--server-arg=", 0) == 0) server_args.push_back(arg.substr(13));
  }
  // --only=A,B: the figures whose names contain A or B.
  std::vector<std::string> only_any;
  for (size_t begin = 0, comma; begin <= only.size(); begin = comma + 1) {
    comma = only.find(',', begin);
    if (comma == std::string::npos) comma = only.size();
    only_any.push_back(only.substr(begin, comma - begin));
  }
  auto wanted = [&](const std::string& name) {
    for (const std::string& part : only_any) {
      if (name.find(part) != std::string::npos) return true;
    }
    return false;
  };
  // A trainer sending ~340 KB messages at kHz rates should keep them in the heap: with glibc's
  // adaptive thresholds every serialized request was a fresh mapping (page faults were ~7% of
  // the machine's cycles, half the client's). The server does the same at start-up.
  mallopt(M_MMAP_THRESHOLD, 64 << 20);
  mallopt(M_TRIM_THRESHOLD, 256 << 20);
  Server server(server_binary, compute_threads, server_args);
  if (!server.ok()) {
    std::fprintf(stderr, "the server did not start\n");
    return 1;
  }
  auto client = ar3l::client::RewardClient::Connect(server.address());
  if (!client.ok()) return 1;
  const auto raw84 = Frames(84, false), png200 = Frames(200, true);
  std::map<std::string, double> f;

  const std::string warm = NewSession(*client);
  Drive(*client, warm, 1, 16, raw84, 1 << 30, 1.0);  // warm up allocator and caches

  // Each figure on a session of its own.
  auto measure = [&](const std::string& name, int streams, int envs,
                     const std::vector<ar3l::v1::Image>& frames, int depth_here) {
    if (!wanted(name)) return;
    f[name] = Drive(*client, NewSession(*client), streams, envs, frames, 1 << 30, seconds, nullptr,
                    depth_here);
  };
  measure("service_frames_per_s_1x16_raw84", 1, 16, raw84, 1);
  measure("service_frames_per_s_1x16_raw84_pipelined", 1, 16, raw84, depth);
  measure("service_frames_per_s_4x16_raw84", 4, 16, raw84, 1);
  measure("service_frames_per_s_4x16_raw84_pipelined", 4, 16, raw84, depth);
  measure("service_frames_per_s_4x16_png200", 4, 16, png200, 1);
  if (wanted("service_p50_ms_single_env")) {
    std::vector<double> latencies;
    Drive(*client, NewSession(*client), 1, 1, raw84, 3000, seconds, &latencies);
    f["service_p50_ms_single_env"] = Percentile(latencies, 0.50);
    f["service_p99_ms_single_env"] = Percentile(latencies, 0.99);
  }

  if (wanted("service_rss_mib_100k_steps")) {
    const double rss_before = server.RssMiB("VmRSS:");
    const std::string long_run = NewSession(*client);  // 4 streams x 16 envs x 1563 steps = 100k
    f["service_frames_per_s_100k_run"] = Drive(*client, long_run, 4, 16, raw84, 1563, 600);
    f["service_rss_mib_100k_steps"] = server.RssMiB("VmRSS:");
    f["service_rss_mib_before_100k"] = rss_before;
    f["service_peak_rss_mib"] = server.RssMiB("VmHWM:");
    auto stats = client->GetStats(long_run);
    if (stats.ok()) f["service_replay_mib_100k_steps"] = stats->replay().bytes() / 1048576.0;
  }

  // Relabelling an off-policy learner's buffer: 100k raw 84 x 84 frames in 100-step episodes
  // (16 envs), as 10 RelabelRewards calls of 10k frames (one call needs all its frames in the
  // client's memory at once: 10k are 210 MB). Then the single-env step latency while
  // relabels run without a pause, beside the figure without them measured above. After the
  // 100k-step run, so that its RSS figures do not include the relabel's buffers.
  if (wanted("relabel")) {
    const std::string buffer_session = NewSession(*client);
    std::vector<ar3l::v1::Observation> buffer;
    buffer.reserve(10000);
    for (int i = 0; i < 10000; ++i) {
      const int episode = i / 100, env = episode % 16;
      ar3l::v1::Observation obs;
      obs.set_env_id("env" + std::to_string(env));
      obs.set_episode_id("ep" + std::to_string(episode));
      obs.set_step(static_cast<uint64_t>(i % 100));
      *obs.mutable_frame() = raw84[(i + episode) % raw84.size()];
      buffer.push_back(std::move(obs));
    }
    // Its own connection, as the clients' relabel does: on a shared one, live requests wait
    // behind the relabel's megabytes of DATA frames.
    ar3l::client::ClientOptions relabel_options;
    relabel_options.max_message_bytes = (64 << 20) - 1;  // other channel args: own connection
    auto relabel_client = ar3l::client::RewardClient::Connect(server.address(), relabel_options);
    if (!relabel_client.ok()) return 1;
    auto relabel_once = [&] {
      auto result = relabel_client->Relabel(buffer_session, buffer, std::nullopt, per_message);
      if (!result.ok()) std::fprintf(stderr, "relabel: %s\n", result.error().ToString().c_str());
      return result.ok();
    };
    relabel_once();  // warm-up
    const auto start = Clock::now();
    int calls = 0;
    for (; calls < 10 && relabel_once(); ++calls) {
    }
    const double elapsed = std::chrono::duration<double>(Clock::now() - start).count();
    f["relabel_frames_per_s_100k"] = calls * 10000.0 / elapsed;
    if (wanted("service_p99_ms_single_env_during_relabel")) {
      std::atomic<bool> stop{false};
      std::atomic<int> background_calls{0};
      std::thread relabels([&] {
        while (!stop.load() && relabel_once()) ++background_calls;
      });
      std::this_thread::sleep_for(std::chrono::milliseconds(500));  // the relabel under way
      std::vector<double> latencies;
      Drive(*client, NewSession(*client), 1, 1, raw84, 3000, seconds, &latencies);
      stop = true;
      relabels.join();
      f["service_p50_ms_single_env_during_relabel"] = Percentile(latencies, 0.50);
      f["service_p90_ms_single_env_during_relabel"] = Percentile(latencies, 0.90);
      f["service_p95_ms_single_env_during_relabel"] = Percentile(latencies, 0.95);
      f["service_p99_ms_single_env_during_relabel"] = Percentile(latencies, 0.99);
      f["relabel_calls_during_latency_run"] = background_calls.load();
    }
    f["service_rss_mib_after_relabel"] = server.RssMiB("VmRSS:");
  }

  for (const auto& [name, value] : f) std::printf("%-36s %12.3f\n", name.c_str(), value);
  ar3l::bench::WriteFlatJson(flat_json, f);
  return 0;
}

// ar3l-cpp-trainer: a C++ trainer of RingWorld against a running ar3l-reward-server, using
// only the C++ client (clients/cpp). It creates a session ("Keep moving clockwise around the
// ring.", k = 1), steps a few RingWorld envs with a random policy through a RewardStream, and
// acts as the scripted teacher: it leases the server's queries and labels them from the
// ground truths (1 when the second position is clockwise-ahead of the first by less than
// half a turn). It prints steps, labels, model version and mean rewards as it goes; once the
// relative model has learned, clockwise moves get higher relative rewards than
// counter-clockwise ones.
//
//   ar3l-cpp-trainer 127.0.0.1:50051 [--steps 2000] [--envs 4] [--episode-length 100]
//                    [--report-every 200] [--session ID] [--seed 1]
// The bearer token, if the server needs one, comes from the environment (AR3L_AUTH_TOKEN).
#include <array>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <string>
#include <vector>

#include "clients/cpp/reward_client.h"
#include "tests/support/synthetic_frames.h"

namespace {

using ar3l::client::LeasedQuery;
using ar3l::client::QueryLabel;
using ar3l::client::RewardBatch;
using ar3l::client::RewardClient;
using ar3l::testing::kRingPositions;

constexpr int kFrameSize = 84;
constexpr char kGoal[] = "Keep moving clockwise around the ring.";
constexpr char kLabelerId[] = "ar3l-cpp-trainer-teacher";

struct Flags {
  std::string address;
  int steps = 2000;
  int envs = 4;
  int episode_length = 100;
  int report_every = 200;
  std::string session_id;  // empty: the client picks one (RewardClient::CreateSession)
  unsigned seed = 1;
};

bool ParseFlags(int argc, char** argv, Flags* flags) {
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    const bool has_value = i + 1 < argc;
    if (arg == "--steps" && has_value) {
      flags->steps = std::atoi(argv[++i]);
    } else if (arg == "--envs" && has_value) {
      flags->envs = std::atoi(argv[++i]);
    } else if (arg == "--episode-length" && has_value) {
      flags->episode_length = std::atoi(argv[++i]);
    } else if (arg == "--report-every" && has_value) {
      flags->report_every = std::atoi(argv[++i]);
    } else if (arg == "--session" && has_value) {
      flags->session_id = argv[++i];
    } else if (arg == "--seed" && has_value) {
      flags->seed = static_cast<unsigned>(std::strtoul(argv[++i], nullptr, 10));
    } else if (flags->address.empty() && arg.rfind("--", 0) != 0) {
      flags->address = arg;
    } else {
      return false;
    }
  }
  return !flags->address.empty() && flags->steps > 0 && flags->envs > 0 &&
         flags->episode_length > 0 && flags->report_every > 0;
}

// Moves of the random policy, as position deltas.
enum Move { kCounterClockwise = 0, kStay = 1, kClockwise = 2 };

// The RingWorld envs: each agent takes a random move per step; episodes have a fixed length.
class RingWorlds {
 public:
  RingWorlds(int count, int episode_length, unsigned seed)
      : episode_length_(episode_length), rng_(seed), envs_(count) {
    for (size_t i = 0; i < envs_.size(); ++i) Reset(i);
  }

  // The observations of the current step of every env.
  std::vector<ar3l::v1::Observation> Observe() const {
    std::vector<ar3l::v1::Observation> batch;
    for (size_t i = 0; i < envs_.size(); ++i) {
      const Env& env = envs_[i];
      const cv::Mat frame = ar3l::testing::RenderRingWorld(env.position, kFrameSize);
      batch.push_back(ar3l::client::ObservationBuilder(std::to_string(i))
                          .Episode(std::to_string(i) + "-" + std::to_string(env.episode))
                          .Step(env.step)
                          .RawRgb8(frame.data, kFrameSize, kFrameSize)
                          .GroundTruth(env.position)
                          .Build());
    }
    return batch;
  }

  // The move that led to the current frame of env `i`, or -1 at an episode's first frame.
  int last_move(size_t i) const { return envs_[i].step == 0 ? -1 : envs_[i].last_move; }

  // Every agent takes a random move; finished episodes start afresh.
  void Act() {
    std::uniform_int_distribution<int> move(kCounterClockwise, kClockwise);
    for (size_t i = 0; i < envs_.size(); ++i) {
      Env& env = envs_[i];
      if (static_cast<int>(env.step) + 1 >= episode_length_) {
        Reset(i);
        continue;
      }
      env.last_move = move(rng_);
      env.position = (env.position + env.last_move - 1 + kRingPositions) % kRingPositions;
      ++env.step;
    }
  }

 private:
  struct Env {
    int position = 0;
    uint64_t step = 0;
    int episode = -1;
    int last_move = kStay;
  };

  void Reset(size_t i) {
    std::uniform_int_distribution<int> start(0, kRingPositions - 1);
    envs_[i].position = start(rng_);
    envs_[i].step = 0;
    ++envs_[i].episode;
  }

  const int episode_length_;
  std::mt19937 rng_;
  std::vector<Env> envs_;
};

// Mean rewards over a reporting window, overall and by the move that led to the frame.
struct RewardMeans {
  double absolute = 0, relative = 0, dual = 0;
  int count = 0;
  std::array<double, 3> relative_by_move{};
  std::array<int, 3> count_by_move{};

  void Add(const RewardBatch& batch, const RingWorlds& worlds) {
    for (size_t i = 0; i < batch.items.size(); ++i) {
      const auto& item = batch.items[i];
      if (!item.ok()) continue;
      absolute += item.absolute;
      relative += item.relative;
      dual += item.dual;
      ++count;
      const int move = worlds.last_move(i);
      if (move < 0) continue;
      relative_by_move[move] += item.relative;
      ++count_by_move[move];
    }
  }
  double Mean(double sum, int n) const { return n > 0 ? sum / n : 0.0; }
  double RelativeAfter(Move move) const {
    return Mean(relative_by_move[move], count_by_move[move]);
  }
};

// The scripted teacher: labels one leased query from its ground truths (-1: it has none).
int ScriptedLabel(const LeasedQuery& query) {
  if (!query.ground_truth_first || !query.ground_truth_second) return -1;
  return ar3l::testing::RingWorldLabel(static_cast<int>(*query.ground_truth_first),
                                       static_cast<int>(*query.ground_truth_second));
}

// One lease of up to 100 queries, labelled and ingested; what cannot be labelled is given
// back. Returns the number of queries leased, or -1 on a call error; adds to `accepted`.
int TeachBatch(const RewardClient& client, const std::string& session_id, int* accepted) {
  auto leased = client.LeaseQueries(session_id, 100, 60000, kLabelerId);
  if (!leased.ok()) {
    std::fprintf(stderr, "LeaseQueries: %s\n", leased.error().ToString().c_str());
    return -1;
  }
  std::vector<QueryLabel> labels;
  std::vector<ar3l::client::QueryFailure> failures;
  for (const LeasedQuery& query : *leased) {
    const int label = ScriptedLabel(query);
    if (label < 0) {
      failures.push_back({query.id, "scripted teacher: no ground truth"});
    } else {
      QueryLabel& item = labels.emplace_back();
      item.query_id = query.id;
      item.label = label;
      item.session_id = query.session_id;  // routes the call through a session proxy
    }
  }
  if (!failures.empty()) (void)client.FailQueries(failures, kLabelerId);
  if (labels.empty()) return static_cast<int>(leased->size());
  auto outcomes = client.IngestLabels(labels);
  if (!outcomes.ok()) {
    std::fprintf(stderr, "IngestLabels: %s\n", outcomes.error().ToString().c_str());
    return -1;
  }
  for (const auto& outcome : *outcomes) {
    if (outcome.accepted()) ++*accepted;
    if (outcome.kind == ar3l::client::LabelOutcome::Kind::kRejected) {
      std::fprintf(stderr, "label rejected: %s\n", outcome.reason.c_str());
    }
  }
  return static_cast<int>(leased->size());
}

// Labels everything pending; returns the number of accepted labels.
int Teach(const RewardClient& client, const std::string& session_id) {
  int accepted = 0;
  while (TeachBatch(client, session_id, &accepted) > 0) {
  }
  return accepted;
}

void Report(int step, int envs, int labels, const RewardClient& client,
            const std::string& session_id, const RewardMeans& means) {
  auto info = client.GetModelInfo(session_id);
  const unsigned long long version = info.ok() ? info->model_version() : 0;
  const ar3l::v1::TrainingMetrics metrics =
      info.ok() ? info->metrics() : ar3l::v1::TrainingMetrics();
  std::printf(
      "step %6d  env steps %7d  labels %5d  model v%-4llu (%llu updates, train acc abs %.2f rel "
      "%.2f)  mean abs "
      "%+.3f rel %+.3f dual %+.3f  rel after cw %+.3f ccw %+.3f stay %+.3f\n",
      step, step * envs, labels, version, static_cast<unsigned long long>(metrics.updates()),
      metrics.absolute_accuracy(), metrics.relative_accuracy(),
      means.Mean(means.absolute, means.count), means.Mean(means.relative, means.count),
      means.Mean(means.dual, means.count), means.RelativeAfter(kClockwise),
      means.RelativeAfter(kCounterClockwise), means.RelativeAfter(kStay));
  std::fflush(stdout);
}

int Run(const Flags& flags) {
  ar3l::client::ClientOptions options;
  if (const char* token = std::getenv("AR3L_AUTH_TOKEN")) options.bearer_token = token;
  auto client = RewardClient::Connect(flags.address, options);
  if (!client.ok()) {
    std::fprintf(stderr, "connect: %s\n", client.error().ToString().c_str());
    return 1;
  }
  ar3l::v1::SessionConfig config;
  config.set_goal(kGoal);
  config.set_k(1);
  config.set_seed(flags.seed);
  auto session = client->CreateSession(flags.session_id, config);
  if (!session.ok()) {
    std::fprintf(stderr, "CreateSession: %s\n", session.error().ToString().c_str());
    return 1;
  }
  std::printf("session %s on %s: %d envs x %d steps\n", session->id().c_str(),
              flags.address.c_str(), flags.envs, flags.steps);

  RingWorlds worlds(flags.envs, flags.episode_length, flags.seed);
  ar3l::client::RewardStream stream = client->OpenStream(session->id());
  RewardMeans means;
  int labels = 0;
  for (int step = 1; step <= flags.steps; ++step) {
    auto batch = stream.Step(worlds.Observe());
    if (!batch.ok()) {
      std::fprintf(stderr, "stream: %s\n", batch.error().ToString().c_str());
      return 1;
    }
    if (!batch->ok()) std::fprintf(stderr, "request: %s\n", batch->error->ToString().c_str());
    for (const auto& item : batch->items) {
      if (!item.ok()) std::fprintf(stderr, "item: %s\n", item.error->ToString().c_str());
    }
    means.Add(*batch, worlds);
    worlds.Act();
    if (step % flags.report_every == 0 || step == flags.steps) {
      labels += Teach(*client, session->id());
      Report(step, flags.envs, labels, *client, session->id(), means);
      means = RewardMeans();
    }
  }
  auto closed = stream.Close();
  if (!closed.ok()) {
    std::fprintf(stderr, "stream close: %s\n", closed.error().ToString().c_str());
    return 1;
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  Flags flags;
  if (!ParseFlags(argc, argv, &flags)) {
    std::fprintf(stderr,
                 "usage: %s ADDRESS [--steps N] [--envs N] [--episode-length N] "
                 "[--report-every N] [--session ID] [--seed N]\n"
                 "  (bearer token from AR3L_AUTH_TOKEN)\n",
                 argv[0]);
    return 2;
  }
  return Run(flags);
}

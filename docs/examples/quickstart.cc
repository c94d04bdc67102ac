// Quick start of the AR3L C++ client (docs/api.md): a session, rewards over a stream, leased
// queries labelled by a hand-written rule, offline training. Built as `docs_quickstart_cpp`
// (target_link_libraries(... PRIVATE ar3l_client)); run as `docs_quickstart_cpp HOST:PORT`.
#include <cstdio>
#include <random>
#include <string>
#include <vector>

#include "clients/cpp/reward_client.h"

using ar3l::client::ObservationBuilder;
using ar3l::client::RewardClient;

int Fail(const char* what, const ar3l::client::Error& error) {
  std::fprintf(stderr, "%s: %s\n", what, error.ToString().c_str());
  return 1;
}

int main(int argc, char** argv) {
  const std::string address = argc > 1 ? argv[1] : "127.0.0.1:50051";
  ar3l::client::ClientOptions options;  // options.bearer_token, options.tls = TlsOptions{...}
  auto client = RewardClient::Connect(address, options);
  if (!client.ok()) return Fail("connect", client.error());

  ar3l::v1::SessionConfig config;
  config.set_goal("Make the image brighter.");
  config.set_k(2);
  config.set_seed(1);
  config.set_ensemble_size(1);  // small models so that the example runs in seconds
  config.set_input_width(48);
  config.set_input_height(48);
  config.set_pairs_per_1000_steps(200);
  const std::string id = "quickstart-cpp-" + std::to_string(std::random_device{}() % 100000);
  auto session = client->CreateSession(id, config);
  if (!session.ok()) return Fail("CreateSession", session.error());

  // Two envs, 40 steps each: env 0 gets brighter, env 1 darker (brightness = ground truth).
  ar3l::client::RewardStream stream = client->OpenStream(id);
  for (int t = 0; t < 40; ++t) {
    std::vector<ar3l::v1::Observation> observations;
    for (int env = 0; env < 2; ++env) {
      const int level = 6 * (env == 0 ? t : 39 - t);
      const std::string rgb(48 * 48 * 3, static_cast<char>(level));
      observations.push_back(ObservationBuilder(std::to_string(env))
                                 .Step(t)
                                 .RawRgb8(rgb, 48, 48)
                                 .GroundTruth(level)
                                 .Build());
    }
    auto batch = stream.Step(std::move(observations));
    if (!batch.ok()) return Fail("StreamRewards", batch.error());
    if (t == 39) {
      std::printf("last rewards: env 0 dual %.3f relative %.0f, env 1 dual %.3f relative %.0f\n",
                  batch->items[0].dual, batch->items[0].relative, batch->items[1].dual,
                  batch->items[1].relative);
    }
  }
  if (auto closed = stream.Close(); !closed.ok()) return Fail("close", closed.error());

  // Be the labeler: long-poll for the sampled pairs, label them from the ground truth.
  auto queries = client->LeaseQueries(id, 100, /*lease_ms=*/60000, "quickstart", 5000);
  if (!queries.ok()) return Fail("LeaseQueries", queries.error());
  std::vector<ar3l::client::QueryLabel> labels;
  for (const ar3l::client::LeasedQuery& q : *queries) {
    ar3l::client::QueryLabel label;
    label.query_id = q.id;
    label.label = q.ground_truth_second.value_or(0) > q.ground_truth_first.value_or(0)
                      ? ar3l::client::kSecondBetter
                      : ar3l::client::kFirstBetter;
    label.provenance.source_backend = "rule";
    labels.push_back(label);
  }
  auto outcomes = client->IngestLabels(labels);
  if (!outcomes.ok()) return Fail("IngestLabels", outcomes.error());
  int accepted = 0;
  for (const auto& outcome : *outcomes) accepted += outcome.accepted() ? 1 : 0;
  std::printf("leased %zu queries, accepted %d labels\n", queries->size(), accepted);

  auto info = client->Train(id, 50);
  if (!info.ok()) return Fail("Train", info.error());
  std::printf("model_version %llu relative accuracy %.3f\n",
              static_cast<unsigned long long>(info->model_version()),
              info->metrics().relative_accuracy());
  if (auto deleted = client->DeleteSession(id); !deleted.ok())
    return Fail("Delete", deleted.error());
  return 0;
}

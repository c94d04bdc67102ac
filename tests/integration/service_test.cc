// The reward service end to end: the real ar3l-reward-server binary on a loopback port, a temp
// database, the C++ client. Full flow, restart, SIGKILL during ingestion, concurrent streams,
// and a bad-input table over every RPC.
#include <gtest/gtest.h>

#include <atomic>
#include <thread>

#include "clients/cpp/observation.h"
#include "clients/cpp/reward_client.h"
#include "clients/cpp/reward_stream.h"
#include "storage/database.h"
#include "tests/client/server_process.h"
#include "tests/client/test_frames.h"
#include "tests/support/synthetic_frames.h"

namespace ar3l::testing {
namespace {

using client::RewardClient;

class ServiceTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(server_.Start());
    Connect();
  }
  void Connect() {
    auto c = RewardClient::Connect(server_.address());
    ASSERT_TRUE(c.ok());
    client_ = std::make_unique<RewardClient>(std::move(*c));
  }
  void Restart(bool kill) {
    if (kill)
      server_.Kill();
    else
      EXPECT_EQ(server_.Stop(), 0) << server_.ReadLog();
    ASSERT_TRUE(server_.Start());
    Connect();
  }
  std::string CreateSession(const std::string& id, uint32_t k = 1) {
    v1::SessionConfig config;
    config.set_goal(kRingGoal);
    config.set_k(k);
    config.set_seed(11);
    config.set_checkpoint_every_versions(1);
    auto session = client_->CreateSession(id, config);
    EXPECT_TRUE(session.ok()) << session.error().ToString();
    return id;
  }
  // Steps `envs` random-walking RingWorld envs `steps` times through one stream.
  void Run(const std::string& session, int envs, int steps, unsigned seed) {
    RingEnvs ring(envs, seed);
    auto stream = client_->OpenStream(session);
    for (int t = 0; t < steps; ++t) {
      auto batch = stream.Step(ring.Step());
      ASSERT_TRUE(batch.ok()) << batch.error().ToString();
      ASSERT_TRUE(batch->ok()) << batch->error->ToString();
      for (const auto& item : batch->items) ASSERT_TRUE(item.ok()) << item.error->ToString();
    }
    ASSERT_TRUE(stream.Close().ok());
  }
  // The scripted teacher over every pending query: returns how many were labelled.
  int LabelAll(const std::string& session) {
    int labelled = 0;
    for (;;) {
      auto leased = client_->LeaseQueries(session, 500, 60000, "teacher", 200);
      EXPECT_TRUE(leased.ok());
      if (!leased.ok() || leased->empty()) return labelled;
      std::vector<client::QueryLabel> labels;
      for (const auto& q : *leased) {
        labels.push_back({q.id,
                          RingWorldLabel(static_cast<int>(*q.ground_truth_first),
                                         static_cast<int>(*q.ground_truth_second)),
                          {}});
      }
      auto outcomes = client_->IngestLabels(labels);
      EXPECT_TRUE(outcomes.ok());
      for (const auto& o : *outcomes) EXPECT_TRUE(o.accepted()) << o.reason;
      labelled += static_cast<int>(labels.size());
    }
  }
  uint64_t Counter(const std::string& session, uint64_t (v1::Counters::*field)() const) {
    auto stats = client_->GetStats(session);
    return stats.ok() ? (stats->counters().*field)() : 0;
  }
  template <typename Predicate>
  static bool WaitFor(Predicate done, int seconds = 60) {
    for (int i = 0; i < seconds * 10 && !done(); ++i)
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    return done();
  }

  ServerProcess server_;
  std::unique_ptr<RewardClient> client_;
};

TEST_F(ServiceTest, FullFlowQueriesLabelsTrainingAndARestart) {
  const std::string id = CreateSession("ring");
  const v1::Observation probe = RingObservation("probe", "p", 0, 3);
  auto before = client_->ComputeRewards(id, {probe});
  ASSERT_TRUE(before.ok());
  Run(id, 4, 2000, 1);  // 8000 env steps: 400 queries at 50 per 1000
  ASSERT_TRUE(WaitFor([&] { return Counter(id, &v1::Counters::queries_sampled) >= 400; }));
  EXPECT_EQ(Counter(id, &v1::Counters::queries_sampled), 400u);
  EXPECT_EQ(Counter(id, &v1::Counters::queries_pending), 400u);
  EXPECT_EQ(LabelAll(id), 400);
  EXPECT_EQ(Counter(id, &v1::Counters::queries_labelled), 400u);

  Run(id, 4, 500, 2);  // 2000 more steps owe 100 updates now that labels exist
  ASSERT_TRUE(WaitFor([&] {
    auto info = client_->GetModelInfo(id);
    return info.ok() && info->metrics().updates() >= 100;
  }));
  auto info = client_->GetModelInfo(id);
  EXPECT_GE(info->model_version(), 2u);
  EXPECT_EQ(info->labels_total(), 400u);
  auto after = client_->ComputeRewards(id, {RingObservation("probe2", "p", 0, 3)});
  ASSERT_TRUE(after.ok());
  EXPECT_NE(after->items[0].absolute, before->items[0].absolute);
  EXPECT_GT(after->items[0].model_version, 0u);

  // A clean restart brings back the session, its model and its queries.
  Restart(/*kill=*/false);
  auto restored = client_->GetModelInfo(id);
  ASSERT_TRUE(restored.ok()) << restored.error().ToString();
  EXPECT_GE(restored->model_version(), info->model_version());
  EXPECT_EQ(restored->labels_total(), 400u);
  EXPECT_EQ(Counter(id, &v1::Counters::queries_labelled), 400u);
  auto session = client_->GetSession(id);
  ASSERT_TRUE(session.ok());
  EXPECT_EQ(session->config().k(), 1u);
}

TEST_F(ServiceTest, SigkillDuringIngestionLosesNoAcknowledgedLabel) {
  const std::string id = CreateSession("durable");
  std::vector<int64_t> acknowledged;
  std::atomic<bool> stop{false};
  std::thread ingester([&] {
    for (int i = 0; !stop; ++i) {
      client::PairLabel pair;
      pair.session_id = id;
      pair.first = client::EncodedImage(RingPng(i % 12));
      pair.second = client::EncodedImage(RingPng((i + 1) % 12));
      pair.label = 1;
      auto outcome = client_->IngestLabels(std::vector<client::PairLabel>{pair});
      if (!outcome.ok()) return;  // the server is gone
      if ((*outcome)[0].accepted()) acknowledged.push_back((*outcome)[0].label_id);
    }
  });
  ASSERT_TRUE(WaitFor([&] { return acknowledged.size() >= 60; }, 60));
  server_.Kill();
  stop = true;
  ingester.join();
  {
    auto db = storage::Database::Open(server_.db_path());
    ASSERT_TRUE(db.ok()) << db.status().ToString();
    EXPECT_TRUE((*db)->CheckIntegrity().ok());
    for (int64_t label_id : acknowledged)
      EXPECT_TRUE((*db)->labels().Get(label_id).ok()) << label_id;
  }
  ASSERT_TRUE(server_.Start());
  Connect();
  auto info = client_->GetModelInfo(id);
  ASSERT_TRUE(info.ok());
  EXPECT_GE(info->labels_total(), acknowledged.size());
  std::printf("acknowledged %zu labels before SIGKILL; %llu stored after restart\n",
              acknowledged.size(), static_cast<unsigned long long>(info->labels_total()));
}

TEST_F(ServiceTest, EightConcurrentStreamsAccountForEveryResponse) {
  const std::string id = CreateSession("busy", 16);
  std::atomic<uint64_t> sent{0}, answered{0}, errors{0};
  std::vector<std::thread> clients;
  const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(6);
  for (int c = 0; c < 8; ++c) {
    clients.emplace_back([&, c] {
      auto stream = client_->OpenStream(id);
      uint64_t step = 0;
      while (std::chrono::steady_clock::now() < until) {
        std::vector<v1::Observation> batch;
        for (int e = 0; e < 4; ++e) {
          batch.push_back(RingObservation("c" + std::to_string(c) + "e" + std::to_string(e), "0",
                                          step, static_cast<int>((step + e) % 12)));
        }
        ++sent;
        auto result = stream.Step(std::move(batch));
        if (!result.ok() || !result->ok() || result->items.size() != 4) {
          ++errors;
          break;
        }
        for (const auto& item : result->items) errors += item.ok() ? 0 : 1;
        ++answered;
        ++step;
      }
      if (!stream.Close().ok()) ++errors;
    });
  }
  for (auto& t : clients) t.join();
  std::printf("8 streams: %llu requests, %llu answered\n",
              static_cast<unsigned long long>(sent.load()),
              static_cast<unsigned long long>(answered.load()));
  EXPECT_EQ(errors.load(), 0u);
  EXPECT_EQ(sent.load(), answered.load());
  EXPECT_GT(answered.load(), 80u);
  EXPECT_EQ(Counter(id, &v1::Counters::frames), answered.load() * 4);
  auto server_wide = client_->GetStats("");
  ASSERT_TRUE(server_wide.ok());
  EXPECT_EQ(server_wide->sessions(), 1u);
  EXPECT_EQ(server_wide->counters().frames(), answered.load() * 4);
  EXPECT_GT(server_wide->replay().capacity_bytes(), 0u);
}

// Every RPC with bad input answers with the right code and a message naming the problem,
// and the server keeps serving.
TEST_F(ServiceTest, BadInputTableOverEveryRpc) {
  const std::string id = CreateSession("target");
  using grpc::StatusCode;
  struct Case {
    const char* name;
    std::function<client::Result<void>()> call;
    StatusCode code;
    const char* message_part;
  };
  auto as_void = [](auto result) -> client::Result<void> {
    if (result.ok()) return client::Result<void>();
    return result.error();
  };
  auto config = [](auto mutate) {
    v1::SessionConfig c;
    c.set_goal(kRingGoal);
    mutate(c);
    return c;
  };
  auto observations = [](int n) {
    std::vector<v1::Observation> out;
    for (int i = 0; i < n; ++i) out.push_back(RingObservation("e", "0", 0, 0));
    return out;
  };
  std::vector<Case> cases = {
      {"CreateSession alpha",
       [&] {
         return as_void(client_->CreateSession("a", config([](auto& c) { c.set_alpha(2); })));
       },
       StatusCode::INVALID_ARGUMENT, "alpha"},
      {"CreateSession backbone",
       [&] {
         return as_void(
             client_->CreateSession("b", config([](auto& c) { c.set_backbone("vgg"); })));
       },
       StatusCode::INVALID_ARGUMENT, "backbone"},
      {"CreateSession goal",
       [&] {
         return as_void(client_->CreateSession("c", config([](auto& c) { c.clear_goal(); })));
       },
       StatusCode::INVALID_ARGUMENT, "goal"},
      {"CreateSession input",
       [&] {
         return as_void(
             client_->CreateSession("d", config([](auto& c) { c.set_input_width(10); })));
       },
       StatusCode::INVALID_ARGUMENT, "model input"},
      {"CreateSession id",
       [&] { return as_void(client_->CreateSession("no spaces", config([](auto&) {}))); },
       StatusCode::INVALID_ARGUMENT, "session_id"},
      {"CreateSession duplicate",
       [&] { return as_void(client_->CreateSession(id, config([](auto&) {}))); },
       StatusCode::ALREADY_EXISTS, "already exists"},
      {"GetSession unknown", [&] { return as_void(client_->GetSession("nope")); },
       StatusCode::NOT_FOUND, "nope"},
      {"GetSession empty", [&] { return as_void(client_->GetSession("")); },
       StatusCode::INVALID_ARGUMENT, "session_id"},
      {"DeleteSession unknown", [&] { return client_->DeleteSession("nope"); },
       StatusCode::NOT_FOUND, "nope"},
      {"ComputeRewards unknown",
       [&] { return as_void(client_->ComputeRewards("nope", observations(1))); },
       StatusCode::NOT_FOUND, "nope"},
      {"ComputeRewards too many",
       [&] {
         std::vector<v1::Observation> many(
             4097, client::ObservationBuilder("e").RawRgb8(std::string(3, '\0'), 1, 1).Build());
         return as_void(client_->ComputeRewards(id, many));
       },
       StatusCode::RESOURCE_EXHAUSTED, "4097"},
      {"LeaseQueries max", [&] { return as_void(client_->LeaseQueries(id, 5000)); },
       StatusCode::INVALID_ARGUMENT, "max_queries"},
      {"LeaseQueries unknown", [&] { return as_void(client_->LeaseQueries("nope", 5)); },
       StatusCode::NOT_FOUND, "nope"},
      {"IngestLabels too many",
       [&] { return as_void(client_->IngestLabels(std::vector<client::QueryLabel>(1001))); },
       StatusCode::RESOURCE_EXHAUSTED, "1001"},
      {"GetModelInfo unknown", [&] { return as_void(client_->GetModelInfo("nope")); },
       StatusCode::NOT_FOUND, "nope"},
      {"Train without labels", [&] { return as_void(client_->Train(id, 5)); },
       StatusCode::FAILED_PRECONDITION, "no labels"},
      {"Train too many", [&] { return as_void(client_->Train(id, 200000)); },
       StatusCode::INVALID_ARGUMENT, "updates"},
      {"ExportCheckpoint version", [&] { return as_void(client_->ExportCheckpoint(id, 99)); },
       StatusCode::NOT_FOUND, "99"},
      {"ImportCheckpoint garbage",
       [&] {
         v1::Checkpoint checkpoint;
         checkpoint.set_session_id(id);
         checkpoint.set_data("definitely not a checkpoint");
         return as_void(client_->ImportCheckpoint(checkpoint));
       },
       StatusCode::INVALID_ARGUMENT, "checkpoint"},
      {"GetStats unknown", [&] { return as_void(client_->GetStats("nope")); },
       StatusCode::NOT_FOUND, "nope"},
      {"ComputeRewards over the message limit",
       [&] {
         std::vector<v1::Observation> big = {RingObservation("e", "0", 0, 0)};
         big[0].mutable_frame()->set_data(std::string(70 << 20, 'x'));
         return as_void(client_->ComputeRewards(id, big));
       },
       StatusCode::RESOURCE_EXHAUSTED, ""},
  };
  for (const Case& c : cases) {
    auto result = c.call();
    ASSERT_FALSE(result.ok()) << c.name;
    EXPECT_EQ(result.error().code, c.code) << c.name << ": " << result.error().ToString();
    EXPECT_NE(result.error().message.find(c.message_part), std::string::npos)
        << c.name << ": " << result.error().message;
  }

  // Per-item problems: bad frames, bad labels, unknown queries.
  std::vector<v1::Observation> mixed = {
      RingObservation("e", "0", 0, 0), RingObservation("f", "0", 0, 0),
      RingObservation("g", "0", 0, 0), RingObservation("h", "0", 0, 0)};
  mixed[1].mutable_frame()->set_data("short");
  mixed[2].mutable_frame()->set_encoding(v1::Image::ENCODING_UNSPECIFIED);
  mixed[3].mutable_frame()->set_encoding(v1::Image::PNG);  // raw bytes claimed as PNG
  auto rewards = client_->ComputeRewards(id, mixed);
  ASSERT_TRUE(rewards.ok());
  EXPECT_TRUE(rewards->items[0].ok());
  for (int i = 1; i < 4; ++i) {
    ASSERT_FALSE(rewards->items[i].ok()) << i;
    EXPECT_EQ(rewards->items[i].error->code, StatusCode::INVALID_ARGUMENT);
    EXPECT_NE(rewards->items[i].error->message.find("observations[" + std::to_string(i) + "]"),
              std::string::npos)
        << rewards->items[i].error->message;
  }
  auto labels = client_->IngestLabels(std::vector<client::QueryLabel>{{123456, 1, {}}, {1, 7, {}}});
  ASSERT_TRUE(labels.ok());
  EXPECT_EQ((*labels)[0].kind, client::LabelOutcome::Kind::kRejected);
  EXPECT_EQ((*labels)[1].kind, client::LabelOutcome::Kind::kRejected);
  auto failed = client_->FailQueries({{123456, "gave up"}});
  ASSERT_TRUE(failed.ok());
  EXPECT_FALSE((*failed)[0].ok());
  EXPECT_EQ((*failed)[0].error->code, StatusCode::NOT_FOUND);

  auto health = client_->HealthCheck();
  ASSERT_TRUE(health.ok());
  EXPECT_EQ(*health, grpc::health::v1::HealthCheckResponse::SERVING);
  EXPECT_TRUE(client_->ComputeRewards(id, observations(1)).ok());
}

}  // namespace
}  // namespace ar3l::testing

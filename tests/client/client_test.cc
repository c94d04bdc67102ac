// The C++ client against the real ar3l-reward-server binary (one fresh server per test).
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "clients/cpp/reward_client.h"
#include "tests/client/server_process.h"
#include "tests/client/test_frames.h"
#include "tests/support/synthetic_frames.h"

namespace ar3l::testing {
namespace {

using client::Error;
using client::LabelOutcome;
using client::ObservationBuilder;
using client::RewardBatch;
using client::RewardClient;
using client::RewardItem;
using client::RewardStream;

v1::SessionConfig RingConfig() {
  v1::SessionConfig config;
  config.set_goal(kRingGoal);
  config.set_k(1);
  config.set_seed(7);
  return config;
}

void ExpectValidReward(const RewardItem& item, const std::string& where) {
  ASSERT_TRUE(item.ok()) << where << ": " << item.error->ToString();
  EXPECT_TRUE(std::isfinite(item.absolute)) << where;
  EXPECT_GE(item.absolute, -1.0f) << where;
  EXPECT_LE(item.absolute, 1.0f) << where;
  EXPECT_TRUE(item.relative == -1.0f || item.relative == 0.0f || item.relative == 1.0f) << where;
  EXPECT_GE(item.dual, -1.0f) << where;
  EXPECT_LE(item.dual, 1.0f) << where;
}

class ClientTest : public ServerTest {
 protected:
  void SetUp() override {
    ServerTest::SetUp();
    if (HasFatalFailure()) return;
    auto connected = RewardClient::Connect(server().address());
    ASSERT_TRUE(connected.ok()) << connected.error().ToString();
    client_.emplace(std::move(*connected));
  }
  // The client goes first: with a connection open the server takes ~5 s longer to stop.
  void TearDown() override {
    client_.reset();
    ServerTest::TearDown();
  }

  const RewardClient& client() const { return *client_; }

  std::string CreateRingSession(const std::string& id) {
    auto session = client().CreateSession(id, RingConfig());
    EXPECT_TRUE(session.ok()) << session.error().ToString();
    return session.ok() ? session->id() : id;
  }

 private:
  std::optional<RewardClient> client_;
};

TEST_F(ClientTest, HealthCheckIsServing) {
  auto server_wide = client().HealthCheck();
  ASSERT_TRUE(server_wide.ok()) << server_wide.error().ToString();
  EXPECT_EQ(*server_wide, grpc::health::v1::HealthCheckResponse::SERVING);

  auto unknown = client().HealthCheck("no.such.Service");
  ASSERT_FALSE(unknown.ok());
  EXPECT_EQ(unknown.error().code, grpc::StatusCode::NOT_FOUND);
}

TEST_F(ClientTest, SessionCreateGetListDeleteRoundTrip) {
  auto created = client().CreateSession("round-trip", RingConfig());
  ASSERT_TRUE(created.ok()) << created.error().ToString();
  EXPECT_EQ(created->id(), "round-trip");
  EXPECT_EQ(created->config().goal(), kRingGoal);
  EXPECT_EQ(created->config().k(), 1u);
  EXPECT_EQ(created->model_version(), 0u);

  auto again = client().CreateSession("round-trip", RingConfig());
  ASSERT_FALSE(again.ok());
  EXPECT_EQ(again.error().code, grpc::StatusCode::ALREADY_EXISTS);

  auto chosen = client().CreateSession("", RingConfig());
  ASSERT_TRUE(chosen.ok()) << chosen.error().ToString();
  // Named by the client (so a session-routing proxy can hash the call): "s-" + 16 hex digits.
  EXPECT_EQ(chosen->id().size(), 18u) << chosen->id();
  EXPECT_EQ(chosen->id().rfind("s-", 0), 0u) << chosen->id();
  EXPECT_EQ(chosen->id().find_first_not_of("0123456789abcdef", 2), std::string::npos)
      << chosen->id();

  auto got = client().GetSession("round-trip");
  ASSERT_TRUE(got.ok()) << got.error().ToString();
  EXPECT_EQ(got->config().goal(), kRingGoal);
  EXPECT_EQ(got->config().k(), 1u);
  EXPECT_EQ(got->config().seed(), 7u);

  auto listed = client().ListAllSessions();
  ASSERT_TRUE(listed.ok()) << listed.error().ToString();
  std::set<std::string> ids;
  for (const auto& session : *listed) ids.insert(session.id());
  EXPECT_EQ(ids, (std::set<std::string>{"round-trip", chosen->id()}));

  auto page = client().ListSessions(1);
  ASSERT_TRUE(page.ok()) << page.error().ToString();
  EXPECT_EQ(page->sessions_size(), 1);
  EXPECT_FALSE(page->next_page_token().empty());

  ASSERT_TRUE(client().DeleteSession("round-trip").ok());
  auto gone = client().GetSession("round-trip");
  ASSERT_FALSE(gone.ok());
  EXPECT_EQ(gone.error().code, grpc::StatusCode::NOT_FOUND);
  auto deleted_twice = client().DeleteSession("round-trip");
  ASSERT_FALSE(deleted_twice.ok());
  EXPECT_EQ(deleted_twice.error().code, grpc::StatusCode::NOT_FOUND);
}

TEST_F(ClientTest, ComputeRewardsReportsABadItemAndRewardsTheOthers) {
  const std::string session = CreateRingSession("batch");
  std::vector<v1::Observation> batch;
  batch.push_back(RingObservation("0", "e", 0, 3));
  batch.push_back(ObservationBuilder("1").Step(0).Encoded(RingPng(5)).GroundTruth(5).Build());
  batch.push_back(ObservationBuilder("2").Step(0).RawRgb8(std::string(10, '\0'), 84, 84).Build());
  batch.push_back(ObservationBuilder("3").Step(0).Encoded("not an image").Build());
  batch.push_back(RingObservation("4", "e", 0, 9));

  auto rewards = client().ComputeRewards(session, batch, 42);
  ASSERT_TRUE(rewards.ok()) << rewards.error().ToString();
  EXPECT_EQ(rewards->request_id, 42u);
  EXPECT_FALSE(rewards->error.has_value());
  ASSERT_EQ(rewards->items.size(), batch.size());
  for (int i : {0, 1, 4}) {
    ExpectValidReward(rewards->items[i], "items[" + std::to_string(i) + "]");
    EXPECT_EQ(rewards->items[i].relative, 0.0f) << "first frame of an episode";
    EXPECT_EQ(rewards->items[i].model_version, 0u);
  }
  for (int i : {2, 3}) {
    const RewardItem& item = rewards->items[i];
    ASSERT_FALSE(item.ok()) << "items[" << i << "]";
    EXPECT_EQ(item.error->code, grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_NE(item.error->message.find("observations[" + std::to_string(i) + "]"),
              std::string::npos)
        << item.error->message;
  }

  // The next step of env 0 is compared with its first frame.
  auto next = client().ComputeRewards(session, {RingObservation("0", "e", 1, 4)});
  ASSERT_TRUE(next.ok()) << next.error().ToString();
  ASSERT_EQ(next->items.size(), 1u);
  ExpectValidReward(next->items[0], "step 1");
}

TEST_F(ClientTest, UnknownSessionIsNotFoundWithCodeAndMessage) {
  auto session = client().GetSession("no-such-session");
  ASSERT_FALSE(session.ok());
  EXPECT_EQ(session.error().code, grpc::StatusCode::NOT_FOUND);
  EXPECT_FALSE(session.error().message.empty());
  EXPECT_EQ(session.error().ToString().rfind("NOT_FOUND: ", 0), 0u) << session.error().ToString();

  auto rewards = client().ComputeRewards("no-such-session", {RingObservation("0", "e", 0, 1)});
  ASSERT_FALSE(rewards.ok());
  EXPECT_EQ(rewards.error().code, grpc::StatusCode::NOT_FOUND);
  EXPECT_FALSE(rewards.error().message.empty());

  EXPECT_EQ(client().GetModelInfo("no-such-session").error().code, grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(client().Train("no-such-session", 1).error().code, grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(client().ExportCheckpoint("no-such-session").error().code, grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(client().GetStats("no-such-session").error().code, grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(client().LeaseQueries("no-such-session", 1).error().code, grpc::StatusCode::NOT_FOUND);

  // Ids that cannot travel as routing metadata still reach the server, which rejects them.
  auto bad_id = client().GetSession("bad\nid");
  ASSERT_FALSE(bad_id.ok());
  EXPECT_NE(bad_id.error().code, grpc::StatusCode::OK);
  auto empty_id = client().GetSession("");
  ASSERT_FALSE(empty_id.ok());
  EXPECT_EQ(empty_id.error().code, grpc::StatusCode::INVALID_ARGUMENT);
}

TEST_F(ClientTest, StreamAnswersInOrderAndSurvivesABadRequest) {
  const std::string session = CreateRingSession("stream");
  RewardStream stream = client().OpenStream(session);
  RingEnvs envs(4, 11);
  constexpr int kSteps = 50;
  constexpr int kBadAfterStep = 25;
  constexpr size_t kPipelineDepth = 4;

  std::vector<uint64_t> expected_ids;  // in send order
  std::vector<RewardBatch> answers;
  auto receive_one = [&] {
    auto batch = stream.Receive();
    ASSERT_TRUE(batch.ok()) << batch.error().ToString();
    answers.push_back(std::move(*batch));
  };
  for (int step = 0; step < kSteps; ++step) {
    auto sent = stream.Send(envs.Step());
    ASSERT_TRUE(sent.ok()) << sent.error().ToString();
    expected_ids.push_back(*sent);
    if (step == kBadAfterStep) {
      auto bad = stream.Send("no-such-session", {RingObservation("0", "e", 0, 1)});
      ASSERT_TRUE(bad.ok()) << bad.error().ToString();
      expected_ids.push_back(*bad);
    }
    while (stream.outstanding() >= kPipelineDepth) ASSERT_NO_FATAL_FAILURE(receive_one());
  }
  while (stream.outstanding() > 0) ASSERT_NO_FATAL_FAILURE(receive_one());

  ASSERT_EQ(answers.size(), expected_ids.size());
  for (size_t i = 0; i < answers.size(); ++i) {
    EXPECT_EQ(answers[i].request_id, expected_ids[i]) << "answer " << i;
    const bool is_bad = i == kBadAfterStep + 1;
    if (is_bad) {
      ASSERT_TRUE(answers[i].error.has_value());
      EXPECT_EQ(answers[i].error->code, grpc::StatusCode::NOT_FOUND);
      EXPECT_TRUE(answers[i].items.empty());
      continue;
    }
    ASSERT_TRUE(answers[i].ok()) << "answer " << i << ": " << answers[i].error->ToString();
    ASSERT_EQ(answers[i].items.size(), 4u);
    for (size_t env = 0; env < 4; ++env) {
      ExpectValidReward(answers[i].items[env], "answer " + std::to_string(i));
      if (i == 0) {
        EXPECT_EQ(answers[i].items[env].relative, 0.0f);
      }
    }
  }

  // Step() after pipelining, on the same stream; Receive with nothing sent is refused.
  auto step = stream.Step(envs.Step());
  ASSERT_TRUE(step.ok()) << step.error().ToString();
  EXPECT_EQ(step->items.size(), 4u);
  EXPECT_EQ(stream.Receive().error().code, grpc::StatusCode::FAILED_PRECONDITION);

  auto closed = stream.Close();
  EXPECT_TRUE(closed.ok()) << closed.error().ToString();
  EXPECT_TRUE(stream.finished());
  EXPECT_EQ(stream.Send(envs.Step()).error().code, grpc::StatusCode::FAILED_PRECONDITION);

  auto stats = client().GetStats(session);
  ASSERT_TRUE(stats.ok()) << stats.error().ToString();
  EXPECT_EQ(stats->counters().frames(), 4u * (kSteps + 1));
}

// The server reads ahead of its answers on a stream (decoding the next request while one is
// in inference): a client that sends everything before reading anything must get exactly the
// rewards of a client that steps one request at a time, in order.
TEST_F(ClientTest, ReadAheadGivesTheRewardsOfStepByStep) {
  constexpr int kSteps = 30;  // well past the server's read-ahead, so flow control holds it
  std::vector<std::vector<std::vector<RewardItem>>> runs;
  for (const std::string id : {"stepped", "flooded"}) {
    const std::string session = CreateRingSession(id);
    RewardStream stream = client().OpenStream(session);
    RingEnvs envs(3, 5);
    std::vector<std::vector<RewardItem>> rewards;
    if (id == "stepped") {
      for (int t = 0; t < kSteps; ++t) {
        auto batch = stream.Step(envs.Step());
        ASSERT_TRUE(batch.ok() && batch->ok());
        rewards.push_back(batch->items);
      }
    } else {
      for (int t = 0; t < kSteps; ++t) ASSERT_TRUE(stream.Send(envs.Step()).ok());
      for (int t = 0; t < kSteps; ++t) {
        auto batch = stream.Receive();
        ASSERT_TRUE(batch.ok() && batch->ok());
        EXPECT_EQ(batch->request_id, static_cast<uint64_t>(t));
        rewards.push_back(batch->items);
      }
    }
    ASSERT_TRUE(stream.Close().ok());
    runs.push_back(std::move(rewards));
  }
  for (int t = 0; t < kSteps; ++t) {
    for (size_t env = 0; env < 3; ++env) {
      const RewardItem& a = runs[0][t][env];
      const RewardItem& b = runs[1][t][env];
      ASSERT_TRUE(a.ok() && b.ok());
      EXPECT_EQ(a.absolute, b.absolute) << "step " << t << " env " << env;
      EXPECT_EQ(a.relative, b.relative) << "step " << t << " env " << env;
      EXPECT_EQ(a.dual, b.dual) << "step " << t << " env " << env;
    }
  }
}

TEST_F(ClientTest, LeaseAndIngestRoundTripWithTheScriptedTeacher) {
  const std::string session = CreateRingSession("labels");
  {
    RewardStream stream = client().OpenStream(session);
    RingEnvs envs(4, 5);
    for (int step = 0; step < 150; ++step) {  // 600 env steps: ~30 pairs at 50 per 1000
      auto batch = stream.Step(envs.Step());
      ASSERT_TRUE(batch.ok()) << batch.error().ToString();
    }
  }  // the destructor closes the stream

  std::vector<client::LeasedQuery> queries;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(20);
  while (queries.size() < 4 && std::chrono::steady_clock::now() < deadline) {
    auto leased = client().LeaseQueries(session, 16, 60000, "client-test-teacher", 2000);
    ASSERT_TRUE(leased.ok()) << leased.error().ToString();
    for (auto& query : *leased) queries.push_back(std::move(query));
  }
  ASSERT_GE(queries.size(), 4u) << "the sampler wrote no queries in time";

  std::vector<client::QueryLabel> labels;
  for (const auto& query : queries) {
    EXPECT_GT(query.id, 0);
    EXPECT_EQ(query.session_id, session);
    EXPECT_EQ(query.goal, kRingGoal);
    for (const v1::Image* image : {&query.first, &query.second}) {
      EXPECT_TRUE(image->encoding() == v1::Image::PNG || image->encoding() == v1::Image::JPEG);
      EXPECT_FALSE(image->data().empty());
      EXPECT_GT(image->width(), 0u);
      EXPECT_GT(image->height(), 0u);
    }
    ASSERT_TRUE(query.ground_truth_first && query.ground_truth_second);
    EXPECT_GT(query.lease_deadline_unix_ms, 0);
    labels.push_back({query.id,
                      RingWorldLabel(static_cast<int>(*query.ground_truth_first),
                                     static_cast<int>(*query.ground_truth_second)),
                      {},
                      query.session_id});
  }

  auto outcomes = client().IngestLabels(labels);
  ASSERT_TRUE(outcomes.ok()) << outcomes.error().ToString();
  ASSERT_EQ(outcomes->size(), labels.size());
  for (const LabelOutcome& outcome : *outcomes) {
    EXPECT_EQ(outcome.kind, LabelOutcome::Kind::kAccepted) << outcome.reason;
    EXPECT_GT(outcome.label_id, 0);
  }

  // Idempotent by query id; bad values and unknown ids are rejected per item.
  std::vector<client::QueryLabel> resent = {
      labels[0], {labels[1].query_id, 7, {}, ""}, {987654321, 1, {}, ""}};
  auto second = client().IngestLabels(resent);
  ASSERT_TRUE(second.ok()) << second.error().ToString();
  ASSERT_EQ(second->size(), 3u);
  EXPECT_EQ((*second)[0].kind, LabelOutcome::Kind::kDuplicate);
  EXPECT_EQ((*second)[0].label_id, (*outcomes)[0].label_id);
  EXPECT_EQ((*second)[1].kind, LabelOutcome::Kind::kRejected);
  EXPECT_FALSE((*second)[1].reason.empty());
  EXPECT_EQ((*second)[2].kind, LabelOutcome::Kind::kRejected);

  // Inline pairs for a labeller that works offline.
  std::vector<client::PairLabel> pairs(2);
  pairs[0] = {session,
              client::EncodedImage(RingPng(2)),
              client::EncodedImage(RingPng(4)),
              2.0,
              4.0,
              RingWorldLabel(2, 4),
              {}};
  pairs[1] = pairs[0];
  pairs[1].session_id = "no-such-session";
  auto inline_outcomes = client().IngestLabels(pairs);
  ASSERT_TRUE(inline_outcomes.ok()) << inline_outcomes.error().ToString();
  ASSERT_EQ(inline_outcomes->size(), 2u);
  EXPECT_EQ((*inline_outcomes)[0].kind, LabelOutcome::Kind::kAccepted)
      << (*inline_outcomes)[0].reason;
  EXPECT_EQ((*inline_outcomes)[1].kind, LabelOutcome::Kind::kRejected);

  // Giving back a labelled query or an unknown one fails per item.
  auto failed = client().FailQueries({{labels[0].query_id, "test"}, {987654321, "test"}});
  ASSERT_TRUE(failed.ok()) << failed.error().ToString();
  ASSERT_EQ(failed->size(), 2u);
  ASSERT_FALSE((*failed)[0].ok());
  EXPECT_EQ((*failed)[0].error->code, grpc::StatusCode::FAILED_PRECONDITION);
  ASSERT_FALSE((*failed)[1].ok());
  EXPECT_EQ((*failed)[1].error->code, grpc::StatusCode::NOT_FOUND);

  auto info = client().GetModelInfo(session);
  ASSERT_TRUE(info.ok()) << info.error().ToString();
  EXPECT_EQ(info->labels_total(), labels.size() + 1);
}

TEST_F(ClientTest, TrainExportAndImportCheckpoint) {
  const std::string session = CreateRingSession("train");
  auto untrained = client().Train(session, 2);
  ASSERT_FALSE(untrained.ok());
  EXPECT_EQ(untrained.error().code, grpc::StatusCode::FAILED_PRECONDITION);

  std::vector<client::PairLabel> pairs;
  for (int first = 0; first < kRingPositions; ++first) {
    const int second = (first + 1 + first % 3) % kRingPositions;
    pairs.push_back({session,
                     client::EncodedImage(RingPng(first)),
                     client::EncodedImage(RingPng(second)),
                     double(first),
                     double(second),
                     RingWorldLabel(first, second),
                     {}});
  }
  auto ingested = client().IngestLabels(pairs);
  ASSERT_TRUE(ingested.ok()) << ingested.error().ToString();
  for (const auto& outcome : *ingested) EXPECT_TRUE(outcome.accepted()) << outcome.reason;

  auto trained = client().Train(session, 3);
  ASSERT_TRUE(trained.ok()) << trained.error().ToString();
  EXPECT_GE(trained->model_version(), 1u);
  EXPECT_GE(trained->metrics().updates(), 3u);

  auto rewards = client().ComputeRewards(session, {RingObservation("0", "e", 0, 1)});
  ASSERT_TRUE(rewards.ok()) << rewards.error().ToString();
  EXPECT_EQ(rewards->items.at(0).model_version, trained->model_version());

  auto checkpoint = client().ExportCheckpoint(session);
  ASSERT_TRUE(checkpoint.ok()) << checkpoint.error().ToString();
  EXPECT_FALSE(checkpoint->data().empty());
  EXPECT_EQ(checkpoint->version(), trained->model_version());

  auto imported = client().ImportCheckpoint(*checkpoint);
  ASSERT_TRUE(imported.ok()) << imported.error().ToString();
  EXPECT_GT(imported->model_version(), trained->model_version());

  v1::Checkpoint garbage;
  garbage.set_session_id(session);
  garbage.set_data("certainly not a checkpoint");
  auto rejected = client().ImportCheckpoint(garbage);
  ASSERT_FALSE(rejected.ok());
  EXPECT_EQ(rejected.error().code, grpc::StatusCode::INVALID_ARGUMENT);

  auto stats = client().GetStats();
  ASSERT_TRUE(stats.ok()) << stats.error().ToString();
  EXPECT_EQ(stats->sessions(), 1u);
  EXPECT_FALSE(stats->server_version().empty());
}

// ---- shutdown ---------------------------------------------------------------------------------

// SIGTERM drains: a Train call running when the signal comes finishes with OK, new calls are
// refused UNAVAILABLE, and then the idle stream and connection do not hold the server for
// the rest of its 120 s grace period.
TEST(ShutdownTest, DrainsWorkInProgressAndDoesNotWaitForIdleStreams) {
  ServerProcessOptions options;
  options.extra_args = {"--shutdown-grace-seconds", "120"};
  ServerProcess server(options);
  ASSERT_TRUE(server.Start());
  auto connected = RewardClient::Connect(server.address());
  ASSERT_TRUE(connected.ok());
  RewardClient& client = *connected;
  auto session = client.CreateSession("drain", RingConfig());
  ASSERT_TRUE(session.ok()) << session.error().ToString();
  std::vector<client::PairLabel> pairs;
  for (int first = 0; first < kRingPositions; ++first) {
    const int second = (first + 1) % kRingPositions;
    pairs.push_back({"drain",
                     client::EncodedImage(RingPng(first)),
                     client::EncodedImage(RingPng(second)),
                     double(first),
                     double(second),
                     RingWorldLabel(first, second),
                     {}});
  }
  ASSERT_TRUE(client.IngestLabels(pairs).ok());
  RewardStream idle_stream = client.OpenStream("drain");
  ASSERT_TRUE(idle_stream.Step({RingObservation("0", "e", 0, 1)}).ok());

  using Clock = std::chrono::steady_clock;
  std::optional<client::Result<v1::ModelInfo>> trained;
  Clock::time_point trained_at, exited_at;
  std::thread training([&] {  // ~10 s here; started well before the signal even on a busy machine
    trained.emplace(client.Train("drain", 300));
    trained_at = Clock::now();
  });
  std::this_thread::sleep_for(std::chrono::seconds(2));
  int code = -1;
  std::thread stopper([&] {  // one SIGTERM (a second one ends the process at once)
    code = server.Stop(std::chrono::seconds(150));
    exited_at = Clock::now();
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  auto refused = client.GetModelInfo("drain");
  training.join();
  stopper.join();

  ASSERT_TRUE(trained->ok()) << trained->error().ToString();
  EXPECT_GE((*trained)->metrics().updates(), 300u);
  if (!refused.ok()) {  // unless Train had already finished and the server stopped
    EXPECT_TRUE(refused.error().code == grpc::StatusCode::UNAVAILABLE)
        << refused.error().ToString();
  }
  EXPECT_EQ(code, 0) << server.ReadLog();
  EXPECT_LT(std::chrono::duration<double>(exited_at - trained_at).count(), 30.0)
      << "shutdown waited for the idle stream";
  EXPECT_EQ(server.ReadLog().find("shutdown_grace_expired"), std::string::npos);
  (void)idle_stream.Close();
}

// ---- bearer token ----------------------------------------------------------------------------

class AuthTest : public ServerTest {
 protected:
  ServerProcessOptions Options() override {
    ServerProcessOptions options;
    options.env = {{"AR3L_AUTH_TOKEN", "secret"}};
    return options;
  }

  RewardClient Connect(const std::string& token) {
    client::ClientOptions options;
    options.bearer_token = token;
    auto connected = RewardClient::Connect(server().address(), options);
    EXPECT_TRUE(connected.ok()) << connected.error().ToString();
    return std::move(*connected);
  }
};

TEST_F(AuthTest, RejectsAMissingOrWrongTokenAndAcceptsTheRightOne) {
  for (const std::string token : {"", "wrong", "secret2", "Secret"}) {
    RewardClient client = Connect(token);
    auto listed = client.ListSessions();
    ASSERT_FALSE(listed.ok()) << "token '" << token << "'";
    EXPECT_EQ(listed.error().code, grpc::StatusCode::UNAUTHENTICATED) << "token '" << token << "'";
    EXPECT_EQ(client.CreateSession("s", RingConfig()).error().code,
              grpc::StatusCode::UNAUTHENTICATED);

    // A stream ends at its start; health needs no token.
    RewardStream stream = client.OpenStream("s");
    auto step = stream.Step({RingObservation("0", "e", 0, 1)});
    ASSERT_FALSE(step.ok());
    EXPECT_EQ(step.error().code, grpc::StatusCode::UNAUTHENTICATED);
    EXPECT_TRUE(stream.finished());
    EXPECT_EQ(stream.Close().error().code, grpc::StatusCode::UNAUTHENTICATED);
    auto health = client.HealthCheck();
    ASSERT_TRUE(health.ok()) << health.error().ToString();
    EXPECT_EQ(*health, grpc::health::v1::HealthCheckResponse::SERVING);
  }

  RewardClient client = Connect("secret");
  auto created = client.CreateSession("s", RingConfig());
  ASSERT_TRUE(created.ok()) << created.error().ToString();
  RewardStream stream = client.OpenStream("s");
  auto step = stream.Step({RingObservation("0", "e", 0, 1)});
  ASSERT_TRUE(step.ok()) << step.error().ToString();
  ExpectValidReward(step->items.at(0), "authorized stream");
  EXPECT_TRUE(stream.Close().ok());
  EXPECT_TRUE(client.ListSessions().ok());
}

}  // namespace
}  // namespace ar3l::testing

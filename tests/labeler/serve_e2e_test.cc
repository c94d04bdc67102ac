// `ar3l-labeler serve` end to end: a real reward server, a real labeler process (scripted
// teacher, or the fake VLM through the gemini and openai backends) and a trainer-like client
// stepping RingWorld envs. Labels flow into the session and its model version advances; a
// labeler killed mid-lease loses nothing; LabelerService answers LabelPair and stats; with
// --double-check, inconsistent answers go back (FailQueries) and are never labelled.
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <thread>

#include "ar3l/v1/labeler_service.grpc.pb.h"
#include "clients/cpp/reward_client.h"
#include "clients/cpp/reward_stream.h"
#include "storage/database.h"
#include "tests/client/server_process.h"
#include "tests/client/test_frames.h"
#include "tests/labeler/fake_vlm.h"

namespace ar3l::testing {
namespace {

using client::RewardClient;

constexpr char kKey[] = "e2e-key-0c4d2f";

// The labeler's own gRPC API.
class LabelerStub {
 public:
  explicit LabelerStub(const std::string& address)
      : stub_(v1::LabelerService::NewStub(
            grpc::CreateChannel(address, grpc::InsecureChannelCredentials()))) {}
  v1::LabelerStats Stats() {
    grpc::ClientContext context;
    v1::LabelerStats stats;
    grpc::Status status = stub_->GetLabelerStats(&context, {}, &stats);
    EXPECT_TRUE(status.ok()) << status.error_message();
    return stats;
  }
  grpc::Status LabelPair(const v1::LabelPairRequest& request, v1::LabelPairResponse* response) {
    grpc::ClientContext context;
    return stub_->LabelPair(&context, request, response);
  }

 private:
  std::unique_ptr<v1::LabelerService::Stub> stub_;
};

// A loopback port free right now (for --metrics-listen, which writes no port file).
int FreePort() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in address = {};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  socklen_t length = sizeof(address);
  if (fd < 0 || bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)) != 0 ||
      getsockname(fd, reinterpret_cast<sockaddr*>(&address), &length) != 0) {
    if (fd >= 0) close(fd);
    return 0;
  }
  close(fd);
  return ntohs(address.sin_port);
}

ServerProcessOptions LabelerOptions(std::vector<std::string> args) {
  ServerProcessOptions options;
  options.binary = AR3L_LABELER_PATH;
  options.leading_args = {"serve"};
  options.extra_args = std::move(args);
  options.env = {{"AR3L_TEST_VLM_KEY", kKey}};
  return options;
}

class ServeTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(reward_.Start());
    auto c = RewardClient::Connect(reward_.address());
    ASSERT_TRUE(c.ok());
    client_ = std::make_unique<RewardClient>(std::move(*c));
  }

  void CreateSession(const std::string& id) {
    v1::SessionConfig config;
    config.set_goal(kRingGoal);
    config.set_k(1);
    config.set_seed(5);
    auto session = client_->CreateSession(id, config);
    ASSERT_TRUE(session.ok()) << session.error().ToString();
  }

  // `envs` RingWorld envs stepped `steps` times: 50 queries per 1000 env steps.
  void Run(const std::string& session, int envs, int steps, unsigned seed) {
    RingEnvs ring(envs, seed);
    auto stream = client_->OpenStream(session);
    for (int t = 0; t < steps; ++t) {
      auto batch = stream.Step(ring.Step());
      ASSERT_TRUE(batch.ok() && batch->ok());
    }
    ASSERT_TRUE(stream.Close().ok());
  }

  v1::Counters Counters(const std::string& session) {
    auto stats = client_->GetStats(session);
    return stats.ok() ? stats->counters() : v1::Counters();
  }

  // At least `sampled` queries sampled, every one labelled and its label stored; none pending
  // or leased. (The sampler writes ~50 queries per 1000 env steps, the exact count varies by
  // one or two, and on a busy machine it runs behind the steps: `labels` counts labels as
  // they are stored, so without the floor the wait could end before sampling has.)
  bool AllLabelled(const std::string& session, uint64_t sampled) {
    const v1::Counters c = Counters(session);
    return c.queries_sampled() >= sampled && c.queries_pending() == 0 && c.queries_leased() == 0 &&
           c.labels() == c.queries_sampled();
  }

  template <typename Predicate>
  static bool WaitFor(Predicate done, int seconds = 60) {
    for (int i = 0; i < seconds * 20 && !done(); ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    return done();
  }

  ServerProcess reward_;
  std::unique_ptr<RewardClient> client_;
};

// Two labelers on one database (response cache) both served: the second must refuse at once,
// naming the first.
TEST_F(ServeTest, ASecondLabelerOnTheSameDatabaseExitsNamingTheFirst) {
  const std::vector<std::string> args = {"--reward-server", reward_.address(), "--backend",
                                         "scripted",        "--lease-wait-ms", "200"};
  ServerProcess first(LabelerOptions(args));
  ASSERT_TRUE(first.Start());
  ServerProcessOptions options = LabelerOptions(args);
  options.db_path = first.db_path();
  ServerProcess second(options);
  EXPECT_FALSE(second.Start());
  EXPECT_NE(
      second.ReadLog().find("is in use by ar3l-labeler serve pid " + std::to_string(first.pid())),
      std::string::npos)
      << second.ReadLog();
  EXPECT_EQ(first.Stop(), 0) << first.ReadLog();
}

TEST_F(ServeTest, ScriptedTeacherLabelsFlowAndTheModelAdvances) {
  CreateSession("ring");
  ServerProcess labeler(LabelerOptions({"--reward-server", reward_.address(), "--backend",
                                        "scripted", "--scripted-cyclic-period", "12",
                                        "--in-flight", "4", "--lease-wait-ms", "200"}));
  ASSERT_TRUE(labeler.Start());
  Run("ring", 4, 1000, 1);  // 4000 env steps: ~200 queries
  // The labeler works asynchronously: wait until it has labelled every sampled query.
  ASSERT_TRUE(WaitFor([&] { return AllLabelled("ring", 195); }))
      << Counters("ring").DebugString() << labeler.ReadLog();
  const v1::Counters counters = Counters("ring");
  EXPECT_GE(counters.queries_sampled(), 195u);
  EXPECT_EQ(counters.queries_labelled(), counters.queries_sampled());
  EXPECT_EQ(counters.queries_failed(), 0u);
  Run("ring", 4, 500, 2);  // steps that owe training updates now that labels exist
  ASSERT_TRUE(WaitFor([&] {
    auto info = client_->GetModelInfo("ring");
    return info.ok() && info->model_version() > 0;
  })) << "the model version never advanced";

  // The labeler's own API: stats, and a single pair.
  LabelerStub stub(labeler.address());
  const v1::LabelerStats stats = stub.Stats();
  EXPECT_GE(stats.queries_leased(), counters.queries_sampled());
  EXPECT_GE(stats.labels_accepted(), counters.queries_sampled());
  ASSERT_EQ(stats.backends_size(), 1);
  EXPECT_EQ(stats.backends(0).backend(), "scripted");
  EXPECT_EQ(stats.labels_second_better() + stats.labels_first_better() + stats.labels_equal(),
            stats.backends(0).labels());

  v1::LabelPairRequest pair;
  pair.set_goal(kRingGoal);
  pair.mutable_first()->set_encoding(v1::Image::PNG);
  pair.mutable_first()->set_data(RingPng(3));
  pair.mutable_second()->set_encoding(v1::Image::PNG);
  pair.mutable_second()->set_data(RingPng(4));
  pair.set_ground_truth_first(3);
  pair.set_ground_truth_second(4);
  v1::LabelPairResponse answer;
  ASSERT_TRUE(stub.LabelPair(pair, &answer).ok());
  EXPECT_EQ(answer.label(), 1);
  EXPECT_EQ(answer.source_backend(), "scripted");

  pair.clear_ground_truth_second();
  grpc::Status no_truth = stub.LabelPair(pair, &answer);
  EXPECT_EQ(no_truth.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << no_truth.error_message();
  pair.mutable_second()->set_data("garbage");
  pair.set_ground_truth_second(4);
  grpc::Status bad = stub.LabelPair(pair, &answer);
  EXPECT_EQ(bad.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(bad.error_message().rfind("second", 0), 0u) << bad.error_message();
  EXPECT_EQ(labeler.Stop(), 0) << labeler.ReadLog();
}

TEST_F(ServeTest, FakeVlmThroughGeminiAndOpenAiBackends) {
  FakeVlm fake({"--api-key", kKey});
  ASSERT_TRUE(fake.Start());
  for (const std::string kind : {"gemini", "openai"}) {
    const std::string session = "vlm-" + kind;
    CreateSession(session);
    fake.Reset();
    fake.Configure({{"style", "chatty"}});
    ServerProcess labeler(LabelerOptions(
        {"--reward-server", reward_.address(), "--session", session, "--backend", kind,
         "--model", kind == "gemini" ? "gemini-2.0-flash" : "gpt-4.1-nano", "--base-url",
         fake.base_url(), "--api-key-env", "AR3L_TEST_VLM_KEY", "--prompt", "S2", "--in-flight",
         "8", "--lease-wait-ms", "200"}));
    ASSERT_TRUE(labeler.Start());
    Run(session, 4, 500, 3);  // ~100 queries (50 per 1000 env steps)
    ASSERT_TRUE(WaitFor([&] { return AllLabelled(session, 95); }))
        << Counters(session).DebugString() << labeler.ReadLog();
    const uint64_t sampled = Counters(session).queries_sampled();
    EXPECT_GE(sampled, 95u);
    // RingWorld has 12 distinct frames, so many sampled pairs repeat: the response cache
    // answers those. Every miss costs two turns (S2) at the provider's endpoint.
    LabelerStub stub(labeler.address());
    const v1::LabelerStats stats = stub.Stats();
    EXPECT_EQ(stats.cache_hits() + stats.cache_misses(), sampled);
    EXPECT_GT(stats.cache_hits(), 0u);
    EXPECT_EQ(fake.total_requests(), int64_t(2 * stats.cache_misses()));
    EXPECT_EQ(stats.backends(0).requests(), 2 * stats.cache_misses());
    EXPECT_EQ(labeler.Stop(), 0);
    EXPECT_EQ(labeler.ReadLog().find(kKey), std::string::npos) << "the API key leaked into logs";
  }
}

// --double-check against a VLM that always answers "Image 2" (a pure position bias): every
// pair is inconsistent and none is labelled. Each goes back with FailQueries, reason
// "inconsistent: ...", as a failed attempt, so the server's attempt cap ends it (FAILED); the
// repeat leases are answered from the cache, both orders, and cost nothing.
TEST_F(ServeTest, DoubleCheckGivesInconsistentAnswersBackAndNeverLabelsThem) {
  FakeVlm fake({"--api-key", kKey});
  ASSERT_TRUE(fake.Start());
  fake.Configure({{"mode", "always_second"}});
  CreateSession("biased");
  const int metrics_port = FreePort();
  ASSERT_GT(metrics_port, 0);
  ServerProcess labeler(
      LabelerOptions({"--reward-server", reward_.address(), "--session", "biased", "--backend",
                      "gemini", "--model", "gemini-2.0-flash", "--base-url", fake.base_url(),
                      "--api-key-env", "AR3L_TEST_VLM_KEY", "--double-check", "--lease-wait-ms",
                      "200", "--metrics-listen", "127.0.0.1:" + std::to_string(metrics_port)}));
  ASSERT_TRUE(labeler.Start());
  Run("biased", 4, 200, 7);  // ~40 queries
  auto all_failed = [&] {
    const v1::Counters c = Counters("biased");
    return c.queries_sampled() >= 35 && c.queries_failed() == c.queries_sampled();
  };
  ASSERT_TRUE(WaitFor(all_failed)) << Counters("biased").DebugString() << labeler.ReadLog();
  // The sampler may run behind the steps on a busy machine: once more after a pause, so the
  // figures below are final.
  std::this_thread::sleep_for(std::chrono::milliseconds(1500));
  ASSERT_TRUE(WaitFor(all_failed)) << Counters("biased").DebugString() << labeler.ReadLog();
  const v1::Counters counters = Counters("biased");
  const uint64_t sampled = counters.queries_sampled();
  EXPECT_EQ(counters.labels(), 0u);
  EXPECT_EQ(counters.queries_labelled(), 0u);

  LabelerStub stub(labeler.address());
  const v1::LabelerStats stats = stub.Stats();
  EXPECT_TRUE(stats.double_check());
  EXPECT_EQ(stats.labels_accepted(), 0u);
  // Three attempts per query (the server's cap), each one inconsistent.
  EXPECT_EQ(stats.inconsistent_answers(), 3 * sampled);
  EXPECT_EQ(stats.queries_failed(), stats.inconsistent_answers());
  // Two lookups per attempt; only the first attempt of a distinct pair asks the VLM, in both
  // orders.
  EXPECT_EQ(stats.cache_hits() + stats.cache_misses(), 2 * 3 * sampled);
  EXPECT_LE(stats.cache_misses(), 2 * sampled);
  EXPECT_EQ(fake.total_requests(), int64_t(stats.cache_misses()));

  labeler::HttpClient http({});
  auto metrics = http.Get("http://127.0.0.1:" + std::to_string(metrics_port) + "/metrics");
  ASSERT_TRUE(metrics.ok()) << metrics.status().ToString();
  EXPECT_NE(
      metrics->body.find("ar3l_labeler_inconsistent_answers_total " + std::to_string(3 * sampled)),
      std::string::npos)
      << metrics->body;

  // The reason is the query's last error on the server.
  EXPECT_EQ(labeler.Stop(), 0);
  EXPECT_EQ(reward_.Stop(), 0);
  auto db = storage::Database::Open(reward_.db_path());
  ASSERT_TRUE(db.ok()) << db.status().ToString();
  int checked = 0;
  for (int64_t id = 1; checked < static_cast<int>(sampled) && id < 1000; ++id) {
    auto query = (*db)->queries().Get(id);
    if (!query.ok() || query->session_id != "biased") continue;
    ++checked;
    EXPECT_EQ(query->status, storage::QueryStatus::kFailed) << id;
    EXPECT_EQ(query->attempts, 3) << id;
    EXPECT_EQ(query->last_error.rfind("inconsistent: as asked Image 2 better (label 1); swapped "
                                      "Image 2 better (label 1)",
                                      0),
              0u)
        << query->last_error;
  }
  EXPECT_EQ(checked, static_cast<int>(sampled));
  EXPECT_EQ(labeler.ReadLog().find(kKey), std::string::npos) << "the API key leaked into logs";
}

TEST_F(ServeTest, AKilledLabelerLosesNothing) {
  FakeVlm fake({"--api-key", kKey});
  ASSERT_TRUE(fake.Start());
  CreateSession("durable");
  Run("durable", 4, 500, 4);  // ~100 pending queries (50 per 1000 steps)
  ASSERT_TRUE(WaitFor([&] { return Counters("durable").queries_pending() >= 95; }))
      << Counters("durable").DebugString();

  // The first labeler leases 8 queries and gets stuck on a slow VLM; then it is killed.
  fake.Configure({{"latency_ms", 30000}});
  ServerProcess stuck(LabelerOptions({"--reward-server", reward_.address(), "--backend", "gemini",
                                      "--model", "gemini-2.0-flash", "--base-url", fake.base_url(),
                                      "--api-key-env", "AR3L_TEST_VLM_KEY", "--in-flight", "8",
                                      "--lease-ms", "2000"}));
  ASSERT_TRUE(stuck.Start());
  // 8 leased; at the VLM 8 or fewer (identical RingWorld pairs wait for one answer).
  ASSERT_TRUE(WaitFor([&] {
    return Counters("durable").queries_leased() == 8 && fake.Stats(0)["in_flight"].get<int>() >= 1;
  })) << Counters("durable").DebugString();
  stuck.Kill();
  // A second labeler takes over; the dead one's leases expire and come back to pending.
  fake.Configure({{"latency_ms", 0}});
  ServerProcess healthy(LabelerOptions({"--reward-server", reward_.address(), "--backend",
                                        "gemini", "--model", "gemini-2.0-flash", "--base-url",
                                        fake.base_url(), "--api-key-env", "AR3L_TEST_VLM_KEY",
                                        "--lease-wait-ms", "200"}));
  ASSERT_TRUE(healthy.Start());
  // Everything sampled ends labelled once: nothing pending, leased, failed or duplicated.
  ASSERT_TRUE(WaitFor([&] { return AllLabelled("durable", 95); }))
      << Counters("durable").DebugString() << healthy.ReadLog();
  const v1::Counters counters = Counters("durable");
  EXPECT_GE(counters.queries_sampled(), 95u);
  EXPECT_EQ(counters.queries_labelled(), counters.queries_sampled());
  EXPECT_EQ(counters.queries_failed(), 0u);
  // (A DUPLICATE is possible and harmless: an IngestLabels that timed out on a loaded machine
  // is sent again, and ingestion is idempotent by query id.)
  EXPECT_EQ(healthy.Stop(), 0);
}

TEST_F(ServeTest, SigtermGivesInFlightQueriesBack) {
  FakeVlm fake({"--api-key", kKey});
  ASSERT_TRUE(fake.Start());
  CreateSession("handback");
  Run("handback", 4, 200, 5);  // ~40 queries
  fake.Configure({{"latency_ms", 30000}});
  ServerProcess labeler(LabelerOptions({"--reward-server", reward_.address(), "--backend",
                                        "openai", "--model", "m", "--base-url", fake.base_url(),
                                        "--api-key-env", "AR3L_TEST_VLM_KEY", "--in-flight", "4"}));
  ASSERT_TRUE(labeler.Start());
  ASSERT_TRUE(WaitFor([&] { return Counters("handback").queries_leased() == 4; }));
  const auto start = std::chrono::steady_clock::now();
  EXPECT_EQ(labeler.Stop(), 0) << labeler.ReadLog();
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::seconds(10));
  // Given back at once (not after the 5-minute lease), as untried: pending again, and no
  // attempt counted against the server's cap.
  const v1::Counters counters = Counters("handback");
  EXPECT_EQ(counters.queries_leased(), 0u);
  EXPECT_EQ(counters.queries_pending(), counters.queries_sampled());
  auto leased = client_->LeaseQueries("handback", 1000, 60000, "check");
  ASSERT_TRUE(leased.ok());
  ASSERT_EQ(leased->size(), counters.queries_sampled());
  for (const auto& query : *leased) EXPECT_EQ(query.attempts, 0u) << "query " << query.id;
}

}  // namespace
}  // namespace ar3l::testing

// The reward service end to end: the real ar3l-reward-server binary on a loopback port, a temp
// database, the C++ client. Full flow, restart, SIGKILL during ingestion, concurrent streams,
// and a bad-input table over every RPC.
#include <grpcpp/create_channel.h>
#include <grpcpp/generic/generic_stub.h>
#include <gtest/gtest.h>
#include <sqlite3.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <optional>
#include <thread>

#include "clients/cpp/observation.h"
#include "clients/cpp/reward_client.h"
#include "clients/cpp/reward_stream.h"
#include "storage/database.h"
#include "tests/client/server_process.h"
#include "tests/client/test_frames.h"
#include "tests/support/crafted_checkpoints.h"
#include "tests/support/peak_memory.h"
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
                          {},
                          q.session_id});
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
  auto labels =
      client_->IngestLabels(std::vector<client::QueryLabel>{{123456, 1, {}, ""}, {1, 7, {}, ""}});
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

// A StreamRewards call made through grpc::GenericStub, so that messages can be bytes no
// ComputeRewardsRequest parses from: the answers (in order) and the call's status.
template <typename Response>
struct RawCallResult {
  std::vector<Response> answers;
  grpc::Status status;
};
// One bidirectional call of `method` with `messages` sent as raw bytes, through the generic
// stub (as a client with its own serializer would send them).
template <typename Response>
RawCallResult<Response> RawBidiCall(const std::string& address, const std::string& method,
                                    const std::vector<std::string>& messages) {
  RawCallResult<Response> result;
  grpc::GenericStub stub(grpc::CreateChannel(address, grpc::InsecureChannelCredentials()));
  grpc::CompletionQueue cq;
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  auto call = stub.PrepareCall(&context, method, &cq);
  // One operation at a time, each waited for: `tag` only tells the steps apart in failures.
  auto wait = [&cq](intptr_t expected) {
    void* tag = nullptr;
    bool ok = false;
    EXPECT_TRUE(cq.Next(&tag, &ok));
    EXPECT_EQ(reinterpret_cast<intptr_t>(tag), expected);
    return ok;
  };
  call->StartCall(reinterpret_cast<void*>(1));
  EXPECT_TRUE(wait(1));
  for (const std::string& message : messages) {
    grpc::Slice slice(message);
    grpc::ByteBuffer buffer(&slice, 1);
    call->Write(buffer, reinterpret_cast<void*>(2));
    if (!wait(2)) break;  // the server ended the call
  }
  call->WritesDone(reinterpret_cast<void*>(3));
  (void)wait(3);
  for (;;) {
    grpc::ByteBuffer buffer;
    call->Read(&buffer, reinterpret_cast<void*>(4));
    if (!wait(4)) break;
    std::vector<grpc::Slice> slices;
    EXPECT_TRUE(buffer.Dump(&slices).ok());
    std::string bytes;
    for (const grpc::Slice& s : slices) bytes.append(s.begin(), s.end());
    EXPECT_TRUE(result.answers.emplace_back().ParseFromString(bytes));
  }
  call->Finish(&result.status, reinterpret_cast<void*>(5));
  EXPECT_TRUE(wait(5));
  cq.Shutdown();
  void* tag = nullptr;
  bool ok = false;
  while (cq.Next(&tag, &ok)) {
  }
  return result;
}
using RawStreamResult = RawCallResult<v1::ComputeRewardsResponse>;
RawStreamResult RawStreamRewards(const std::string& address,
                                 const std::vector<std::string>& messages) {
  return RawBidiCall<v1::ComputeRewardsResponse>(address, "/ar3l.v1.RewardService/StreamRewards",
                                                 messages);
}

// A message that does not parse must not look like the end of the stream: that ended the call
// OK with the requests after it never answered.
TEST_F(ServiceTest, StreamRewardsEndsWithAnErrorAtAnUnparseableMessage) {
  const std::string id = CreateSession("raw");
  auto request = [&](uint64_t request_id) {
    v1::ComputeRewardsRequest r;
    r.set_session_id(id);
    r.set_request_id(request_id);
    *r.add_observations() = RingObservation("e", "0", 0, 0);
    return r.SerializeAsString();
  };
  // Field 1 (session_id) claims 16 bytes and has 5.
  const std::string unparseable = std::string("\x0a\x10", 2) + "short";
  v1::ComputeRewardsRequest check;
  ASSERT_FALSE(check.ParseFromString(unparseable));

  const RawStreamResult fine = RawStreamRewards(server_.address(), {request(1), request(2)});
  EXPECT_TRUE(fine.status.ok()) << fine.status.error_message();
  ASSERT_EQ(fine.answers.size(), 2u);
  EXPECT_EQ(fine.answers[1].request_id(), 2u);

  const RawStreamResult broken =
      RawStreamRewards(server_.address(), {request(1), unparseable, request(3)});
  EXPECT_EQ(broken.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT)
      << broken.status.error_message();
  EXPECT_NE(broken.status.error_message().find("requests[1]"), std::string::npos)
      << broken.status.error_message();
  // What came before the bad message is answered; nothing after it is answered OK.
  ASSERT_EQ(broken.answers.size(), 1u);
  EXPECT_EQ(broken.answers[0].request_id(), 1u);
  EXPECT_FALSE(broken.answers[0].has_error());
  EXPECT_TRUE(client_->ComputeRewards(id, {RingObservation("e", "0", 1, 1)}).ok());
}

// A session whose stored config cannot be read (here: hand-edited) is reported and refused on
// its own; the server starts and serves the others, including one seeded at 2^63 (a valid
// CreateSession whose stored config once failed every restart).
// A bf16 session: its config and GetModelInfo say bf16, its rewards are within bf16's
// tolerance of an fp32 session with the same seed, and a restart keeps it in bf16.
TEST_F(ServiceTest, Bf16SessionsInferInBf16AndStaySoOverARestart) {
  std::ifstream cpuinfo("/proc/cpuinfo");
  const std::string flags((std::istreambuf_iterator<char>(cpuinfo)),
                          std::istreambuf_iterator<char>());
  if (flags.find("avx512_bf16") == std::string::npos) {
    v1::SessionConfig config;
    config.set_goal(kRingGoal);
    config.set_inference_precision("bf16");
    auto refused = client_->CreateSession("bf16", config);
    ASSERT_FALSE(refused.ok());
    EXPECT_EQ(refused.error().code, grpc::StatusCode::FAILED_PRECONDITION);
    GTEST_SKIP() << "no AVX-512 BF16 here: checked that bf16 is refused";
  }
  v1::SessionConfig config;
  config.set_goal(kRingGoal);
  config.set_k(1);
  config.set_seed(5);
  const std::string fp32 = "fp32", bf16 = "bf16";
  ASSERT_TRUE(client_->CreateSession(fp32, config).ok());
  config.set_inference_precision("bf16");
  ASSERT_TRUE(client_->CreateSession(bf16, config).ok());
  auto check = [&](const std::string& id, const char* precision) {
    auto info = client_->GetModelInfo(id);
    ASSERT_TRUE(info.ok()) << info.error().ToString();
    EXPECT_EQ(info->inference_precision(), precision) << id;
    auto session = client_->GetSession(id);
    ASSERT_TRUE(session.ok());
    EXPECT_EQ(session->config().inference_precision(), precision) << id;
  };
  check(fp32, "fp32");
  check(bf16, "bf16");
  for (int position = 0; position < 12; ++position) {
    const v1::Observation obs = RingObservation("e", "0", position, position);
    auto a = client_->ComputeRewards(fp32, {obs});
    auto b = client_->ComputeRewards(bf16, {obs});
    ASSERT_TRUE(a.ok() && b.ok());
    EXPECT_NEAR(a->items[0].absolute, b->items[0].absolute, 0.02) << position;
  }
  Restart(/*kill=*/false);
  check(fp32, "fp32");
  check(bf16, "bf16");
  EXPECT_TRUE(client_->ComputeRewards(bf16, {RingObservation("e", "1", 0, 3)}).ok());
}

TEST_F(ServiceTest, ARestartServesEverySessionWhoseConfigReads) {
  v1::SessionConfig config;
  config.set_goal(kRingGoal);
  config.set_seed(uint64_t{1} << 63);
  ASSERT_TRUE(client_->CreateSession("big-seed", config).ok());
  const std::string good = CreateSession("good");
  const std::string bad = CreateSession("bad");
  EXPECT_EQ(server_.Stop(), 0) << server_.ReadLog();
  {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open(server_.db_path().c_str(), &db), SQLITE_OK);
    char* error = nullptr;
    EXPECT_EQ(sqlite3_exec(db,
                           "UPDATE sessions SET config = replace(config, 'seed=11', "
                           "'seed=eleven') WHERE id = 'bad'",
                           nullptr, nullptr, &error),
              SQLITE_OK)
        << (error ? error : "");
    sqlite3_free(error);
    EXPECT_EQ(sqlite3_changes(db), 1);
    sqlite3_close(db);
  }
  ASSERT_TRUE(server_.Start());
  Connect();

  auto restored = client_->GetSession("big-seed");
  ASSERT_TRUE(restored.ok()) << restored.error().ToString();
  EXPECT_EQ(restored->config().seed(), uint64_t{1} << 63);
  EXPECT_TRUE(client_->ComputeRewards(good, {RingObservation("e", "0", 0, 0)}).ok());
  auto listed = client_->ListSessions();
  ASSERT_TRUE(listed.ok()) << listed.error().ToString();
  EXPECT_EQ(listed->sessions_size(), 2);

  auto refused = client_->ComputeRewards(bad, {RingObservation("e", "0", 0, 0)});
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.error().code, grpc::StatusCode::DATA_LOSS) << refused.error().ToString();
  EXPECT_NE(refused.error().message.find("session bad: stored config unreadable"),
            std::string::npos)
      << refused.error().message;
  EXPECT_NE(refused.error().message.find("seed='eleven'"), std::string::npos)
      << refused.error().message;
  const std::string log = server_.ReadLog();
  EXPECT_NE(log.find("\"event\":\"session_unavailable\""), std::string::npos) << log;
  EXPECT_NE(log.find("\"session\":\"bad\""), std::string::npos) << log;
}

// Item 12 of the reliability issue: the error contract of the proto comments, call by call.

// A per-item reason names the item by its position in the request, whichever earlier items
// were rejected and by which layer (the handler, the engine or storage).
TEST_F(ServiceTest, IngestLabelsNamesEachRejectedLabelByItsRequestPosition) {
  const std::string id = CreateSession("labels");
  auto inline_label = [&](const std::string& session, int label) {
    v1::LabelRecord record;
    record.set_label(label);
    v1::InlinePair* pair = record.mutable_inline_pair();
    pair->set_session_id(session);
    pair->mutable_first()->set_encoding(v1::Image::PNG);
    pair->mutable_first()->set_data(RingPng(1));
    pair->mutable_second()->set_encoding(v1::Image::PNG);
    pair->mutable_second()->set_data(RingPng(2));
    return record;
  };
  v1::IngestLabelsRequest request;
  *request.add_labels() = inline_label(id, 1);      // 0: accepted
  request.add_labels()->set_query_id(999999);       // 1: no label (the handler rejects it)
  request.add_labels()->set_label(1);               // 2: neither query_id nor inline_pair
  *request.add_labels() = inline_label("nope", 1);  // 3: unknown session (the engine)
  *request.add_labels() = inline_label(id, 0);      // 4: a frame that does not decode
  request.mutable_labels(4)->mutable_inline_pair()->mutable_second()->set_data("not a png");
  v1::LabelRecord* unknown = request.add_labels();  // 5: unknown query id (storage)
  unknown->set_query_id(999999);
  unknown->set_label(1);
  v1::LabelRecord* bad_value = request.add_labels();  // 6: label 7
  bad_value->set_query_id(999999);
  bad_value->set_label(7);
  auto outcomes = client_->IngestLabels(request);
  ASSERT_TRUE(outcomes.ok()) << outcomes.error().ToString();
  ASSERT_EQ(outcomes->size(), 7u);
  EXPECT_TRUE((*outcomes)[0].accepted()) << (*outcomes)[0].reason;
  for (size_t i = 1; i < outcomes->size(); ++i) {
    const std::string& reason = (*outcomes)[i].reason;
    EXPECT_EQ((*outcomes)[i].kind, client::LabelOutcome::Kind::kRejected) << i;
    EXPECT_EQ(reason.rfind("labels[" + std::to_string(i) + "]", 0), 0u) << i << ": " << reason;
  }
  EXPECT_NE((*outcomes)[1].reason.find("labels[1].label"), std::string::npos);
  EXPECT_NE((*outcomes)[3].reason.find("labels[3].inline_pair.session_id"), std::string::npos)
      << (*outcomes)[3].reason;
  EXPECT_NE((*outcomes)[3].reason.find("nope"), std::string::npos) << (*outcomes)[3].reason;
  EXPECT_NE((*outcomes)[4].reason.find("labels[4].inline_pair.second"), std::string::npos)
      << (*outcomes)[4].reason;
  EXPECT_NE((*outcomes)[5].reason.find("999999"), std::string::npos) << (*outcomes)[5].reason;
  // The proto's own example of a reason.
  EXPECT_EQ((*outcomes)[6].reason, "labels[6].label: must be -1, 0 or 1, got 7");
}

// Observation.env_id and episode_id: "at most 256 bytes", kept per item in every RPC that
// takes observations (a longer one was rewarded, and failed later when sampled into a query).
TEST_F(ServiceTest, ObservationIdsOverTheDocumentedLimitAreItemErrorsInEveryRpc) {
  const std::string id = CreateSession("ids");
  std::vector<v1::Observation> batch = {
      RingObservation("a", "0", 0, 0), RingObservation("b", "0", 0, 1),
      RingObservation(std::string(300, 'e'), "0", 0, 2),
      RingObservation("c", std::string(257, 'p'), 0, 3),
      RingObservation(std::string(256, 'e'), std::string(256, 'p'), 0, 4)};
  auto check = [](const std::vector<client::RewardItem>& items, const std::string& rpc) {
    ASSERT_EQ(items.size(), 5u) << rpc;
    for (int i : {0, 1, 4})
      EXPECT_TRUE(items[i].ok()) << rpc << " " << i << ": " << items[i].error->ToString();
    ASSERT_FALSE(items[2].ok()) << rpc;
    EXPECT_EQ(items[2].error->code, grpc::StatusCode::INVALID_ARGUMENT) << rpc;
    EXPECT_EQ(items[2].error->message, "observations[2].env_id: 300 bytes; at most 256") << rpc;
    ASSERT_FALSE(items[3].ok()) << rpc;
    EXPECT_EQ(items[3].error->code, grpc::StatusCode::INVALID_ARGUMENT) << rpc;
    EXPECT_EQ(items[3].error->message, "observations[3].episode_id: 257 bytes; at most 256") << rpc;
  };
  auto unary = client_->ComputeRewards(id, batch);
  ASSERT_TRUE(unary.ok()) << unary.error().ToString();
  check(unary->items, "ComputeRewards");
  for (auto& obs : batch) obs.set_step(1);
  auto stream = client_->OpenStream(id);
  auto streamed = stream.Step(batch);
  ASSERT_TRUE(streamed.ok()) << streamed.error().ToString();
  ASSERT_TRUE(streamed->ok()) << streamed->error->ToString();
  check(streamed->items, "StreamRewards");
  ASSERT_TRUE(stream.Close().ok());
  auto relabelled = client_->Relabel(id, batch);
  ASSERT_TRUE(relabelled.ok()) << relabelled.error().ToString();
  check(relabelled->items, "RelabelRewards");
  EXPECT_EQ(Counter(id, &v1::Counters::frame_errors), 4u);
  EXPECT_EQ(Counter(id, &v1::Counters::relabel_frame_errors), 2u);

  // FailQueries.labeler_id has the same documented limit as LeaseQueries'.
  auto failed = client_->FailQueries({{1, "gave up"}}, std::string(257, 'l'));
  ASSERT_FALSE(failed.ok());
  EXPECT_EQ(failed.error().code, grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(failed.error().message, "labeler_id: 257 bytes; at most 256");
  EXPECT_TRUE(client_->FailQueries({{1, "gave up"}}, std::string(256, 'l')).ok());
}

// "INVALID_ARGUMENT for ... a page_token that is not a session id".
TEST_F(ServiceTest, ListSessionsRefusesAPageTokenThatIsNotASessionId) {
  CreateSession("a");
  CreateSession("b");
  CreateSession("c");
  for (const std::string& token :
       std::vector<std::string>{"not a session id", "a/b", "a:b", std::string(129, 'x')}) {
    auto page = client_->ListSessions(0, token);
    ASSERT_FALSE(page.ok()) << "'" << token << "' gave " << page->sessions_size() << " sessions";
    EXPECT_EQ(page.error().code, grpc::StatusCode::INVALID_ARGUMENT) << token;
    EXPECT_EQ(page.error().message.rfind("page_token: ", 0), 0u) << page.error().message;
  }
  // A token the server gave stays valid when its session is deleted meanwhile.
  auto first = client_->ListSessions(1);
  ASSERT_TRUE(first.ok()) << first.error().ToString();
  ASSERT_EQ(first->next_page_token(), "a");
  ASSERT_TRUE(client_->DeleteSession("a").ok());
  auto next = client_->ListSessions(1, first->next_page_token());
  ASSERT_TRUE(next.ok()) << next.error().ToString();
  ASSERT_EQ(next->sessions_size(), 1);
  EXPECT_EQ(next->sessions(0).id(), "b");
}

// Every SessionConfig problem is INVALID_ARGUMENT naming the field as "config.<field>: ...".
TEST_F(ServiceTest, EverySessionConfigErrorNamesItsField) {
  struct Case {
    const char* field;
    std::function<void(v1::SessionConfig&)> mutate;
  };
  const std::vector<Case> cases = {
      {"goal", [](auto& c) { c.clear_goal(); }},
      {"goal", [](auto& c) { c.set_goal("two\nlines"); }},
      {"alpha", [](auto& c) { c.set_alpha(2); }},
      {"tau", [](auto& c) { c.set_tau(0.3f); }},
      {"k", [](auto& c) { c.set_k(20000); }},
      {"ensemble_size", [](auto& c) { c.set_ensemble_size(40); }},
      {"ensemble_size", [](auto& c) { c.set_ensemble_size(4000000000u); }},
      {"backbone", [](auto& c) { c.set_backbone("vgg"); }},
      {"input_width", [](auto& c) { c.set_input_width(10); }},
      {"input_height", [](auto& c) { c.set_input_height(2000); }},
      {"input_height",
       [](auto& c) {
         c.set_backbone("resnet18");
         c.set_input_width(64);
         c.set_input_height(20);
       }},
      {"pairs_per_1000_steps", [](auto& c) { c.set_pairs_per_1000_steps(2000); }},
      {"updates_per_1000_steps", [](auto& c) { c.set_updates_per_1000_steps(20000); }},
      {"batch_size", [](auto& c) { c.set_batch_size(5000); }},
      {"learning_rate", [](auto& c) { c.set_learning_rate(2); }},
      {"replay_bytes", [](auto& c) { c.set_replay_bytes(1000); }},
      {"query_image_max_side", [](auto& c) { c.set_query_image_max_side(5); }},
      {"query_image_encoding", [](auto& c) { c.set_query_image_encoding(v1::Image::RAW_RGB8); }},
      {"query_image_jpeg_quality", [](auto& c) { c.set_query_image_jpeg_quality(101); }},
      {"keep_checkpoints", [](auto& c) { c.set_keep_checkpoints(2000); }},
      {"embedding_dim", [](auto& c) { c.set_embedding_dim(5000); }},
      {"head_hidden", [](auto& c) { c.set_head_hidden(5000); }},
      {"replay_keep_fraction", [](auto& c) { c.set_replay_keep_fraction(2); }},
      {"absolute_term",
       [](auto& c) { c.set_absolute_term(static_cast<v1::SessionConfig::AbsoluteTerm>(7)); }},
      {"potential_gamma", [](auto& c) { c.set_potential_gamma(2); }},
      {"query_strategy", [](auto& c) { c.set_query_strategy(static_cast<v1::QueryStrategy>(9)); }},
      {"query_candidates", [](auto& c) { c.set_query_candidates(101); }},
      {"query_uniform_share", [](auto& c) { c.set_query_uniform_share(1.5); }},
      {"audit_fraction", [](auto& c) { c.set_audit_fraction(0.6); }},
      {"audit_fraction", [](auto& c) { c.set_audit_fraction(-0.1); }},
      {"promotion_margin", [](auto& c) { c.set_promotion_margin(-1); }},
      {"relative_equal_fraction", [](auto& c) { c.set_relative_equal_fraction(1.5); }},
      {"noise_filter_quantile", [](auto& c) { c.set_noise_filter_quantile(0.6); }},
      {"noise_filter_warmup_updates",
       [](auto& c) {
         c.set_noise_filter_quantile(0.2);
         c.set_noise_filter_warmup_updates(200000000);
       }},
      {"promotion_gate",
       [](auto& c) {
         c.set_promotion_gate(true);
         c.set_audit_fraction(0);
       }},
      {"inference_precision", [](auto& c) { c.set_inference_precision("fp16"); }},
      {"inference_precision",
       [](auto& c) {
         c.set_backbone("resnet18");
         c.set_inference_precision("bf16");
       }},
  };
  for (const Case& c : cases) {
    v1::SessionConfig config;
    config.set_goal(kRingGoal);
    c.mutate(config);
    auto created = client_->CreateSession("", config);
    ASSERT_FALSE(created.ok()) << c.field;
    EXPECT_EQ(created.error().code, grpc::StatusCode::INVALID_ARGUMENT) << c.field;
    EXPECT_EQ(created.error().message.rfind(std::string("config.") + c.field + ": ", 0), 0u)
        << c.field << ": " << created.error().message;
  }
  auto listed = client_->ListSessions();
  ASSERT_TRUE(listed.ok());
  EXPECT_EQ(listed->sessions_size(), 0);
}

// Counters.labels is "labels stored": as soon as IngestLabels has acknowledged them, not when
// the session's worker gets round to loading them for training (a frozen session, which has
// no worker, never counted new labels at all); once, and again after a restart.
TEST_F(ServiceTest, LabelsCounterCountsAcknowledgedLabelsAtOnce) {
  const std::string live = CreateSession("live");
  v1::SessionConfig frozen_config;
  frozen_config.set_goal(kRingGoal);
  frozen_config.set_frozen(true);
  ASSERT_TRUE(client_->CreateSession("frozen", frozen_config).ok());
  auto ingest = [&](const std::string& session, int label) {
    client::PairLabel pair;
    pair.session_id = session;
    pair.first = client::EncodedImage(RingPng(label + 1));
    pair.second = client::EncodedImage(RingPng(label + 2));
    pair.label = label;
    auto outcomes = client_->IngestLabels(std::vector<client::PairLabel>{pair});
    ASSERT_TRUE(outcomes.ok()) << outcomes.error().ToString();
    ASSERT_EQ(outcomes->size(), 1u);
    EXPECT_EQ((*outcomes)[0].accepted(), label != 7) << (*outcomes)[0].reason;
  };
  auto labels_in = [&](const std::string& session) {
    auto got = client_->GetSession(session);
    EXPECT_TRUE(got.ok());
    const uint64_t from_session = got.ok() ? got->counters().labels() : 0;
    EXPECT_EQ(Counter(session, &v1::Counters::labels), from_session) << session;
    return from_session;
  };
  for (uint64_t n = 1; n <= 10; ++n) {
    ingest(live, static_cast<int>(n % 2));
    ingest("frozen", static_cast<int>(n % 2));
    EXPECT_EQ(labels_in(live), n);
    EXPECT_EQ(labels_in("frozen"), n);
  }
  ingest(live, 7);  // rejected: not stored, not counted
  EXPECT_EQ(labels_in(live), 10u);
  EXPECT_EQ(Counter(live, &v1::Counters::labels_rejected), 1u);
  // The worker loading them for training counts nothing twice.
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  EXPECT_EQ(labels_in(live), 10u);
  EXPECT_EQ(Counter("", &v1::Counters::labels), 20u);
  // Stored labels survive a restart and are counted from the database once.
  Restart(/*kill=*/false);
  EXPECT_EQ(labels_in(live), 10u);
  EXPECT_EQ(labels_in("frozen"), 10u);
  ingest("frozen", 1);
  EXPECT_EQ(labels_in("frozen"), 11u);
  auto listed = client_->ListSessions();
  ASSERT_TRUE(listed.ok());
  ASSERT_EQ(listed->sessions_size(), 2);
  EXPECT_EQ(listed->sessions(0).counters().labels(), 11u);  // "frozen" sorts first
  EXPECT_EQ(listed->sessions(1).counters().labels(), 10u);
}

// ---- a long Train and the end of the call -----------------------------------------------------

// A server with a 2 s shutdown grace period and session "long" with 24 labels; a Train of
// 100000 updates on it would run for about an hour.
class LongTrainTest : public ::testing::Test {
 protected:
  static constexpr int kGraceSeconds = 2;
  void SetUp() override {
    ServerProcessOptions options;
    options.extra_args = {"--shutdown-grace-seconds", std::to_string(kGraceSeconds)};
    server_ = std::make_unique<ServerProcess>(options);
    ASSERT_TRUE(server_->Start());
    client_ = Connect();
    v1::SessionConfig config;
    config.set_goal(kRingGoal);
    config.set_seed(11);
    config.set_pairs_per_1000_steps(0);
    config.set_updates_per_1000_steps(0);  // only Train trains
    auto session = client_->CreateSession("long", config);
    ASSERT_TRUE(session.ok()) << session.error().ToString();
    std::vector<client::PairLabel> labels;
    for (int p = 0; p < 24; ++p) {
      client::PairLabel label;
      label.session_id = "long";
      label.first = RingObservation("x", "x", 0, p % 12).frame();
      label.second = RingObservation("x", "x", 0, (p + 1) % 12).frame();
      label.label = RingWorldLabel(p % 12, (p + 1) % 12);
      labels.push_back(label);
    }
    auto outcomes = client_->IngestLabels(labels);
    ASSERT_TRUE(outcomes.ok()) << outcomes.error().ToString();
  }
  void TearDown() override {
    if (server_->running()) {
      EXPECT_EQ(server_->Stop(), 0) << server_->ReadLog();
    }
  }
  std::unique_ptr<RewardClient> Connect(client::ClientOptions options = {}) {
    auto c = RewardClient::Connect(server_->address(), options);
    EXPECT_TRUE(c.ok());
    return std::make_unique<RewardClient>(std::move(*c));
  }

  std::unique_ptr<ServerProcess> server_;
  std::unique_ptr<RewardClient> client_;
};

// SIGTERM during a Train longer than the grace period: training stops at the grace deadline
// between two updates, the updates run so far are published and checkpointed, the call ends
// UNAVAILABLE saying how far it got, and the process exits at once instead of after the Train.
TEST_F(LongTrainTest, SigtermStopsItAtTheGraceDeadlineAndCheckpointsWhatItDid) {
  using Clock = std::chrono::steady_clock;
  std::optional<client::Result<v1::ModelInfo>> trained;
  std::thread training([&] { trained.emplace(client_->Train("long", 100000)); });
  std::this_thread::sleep_for(std::chrono::seconds(1));
  const auto signalled = Clock::now();
  const int code = server_->Stop(std::chrono::seconds(kGraceSeconds + 20));
  const double seconds = std::chrono::duration<double>(Clock::now() - signalled).count();
  training.join();
  std::printf("SIGTERM to exit during Train(100000): %.2f s\n", seconds);
  EXPECT_EQ(code, 0) << server_->ReadLog();
  EXPECT_LT(seconds, kGraceSeconds + 5.0);
  EXPECT_GT(seconds, kGraceSeconds - 0.5) << "Train did not run to the grace deadline";
  ASSERT_FALSE(trained->ok());
  EXPECT_EQ(trained->error().code, grpc::StatusCode::UNAVAILABLE) << trained->error().ToString();
  const std::string& message = trained->error().message;
  const std::string prefix = "server shutting down: Train stopped after ";
  ASSERT_EQ(message.rfind(prefix, 0), 0u) << message;
  const uint64_t done = std::stoull(message.substr(prefix.size()));
  EXPECT_GT(done, 0u) << message;
  EXPECT_NE(message.find(" of 100000 updates"), std::string::npos) << message;

  ASSERT_TRUE(server_->Start());
  client_ = Connect();
  auto info = client_->GetModelInfo("long");
  ASSERT_TRUE(info.ok()) << info.error().ToString();
  EXPECT_EQ(info->model_version(), 1u);
  EXPECT_EQ(info->latest_checkpoint_version(), 1u);
  EXPECT_EQ(info->metrics().updates(), done);
}

// A client that gives up on a Train (deadline, cancel) stops it: the session's trainer is free
// for the next call at once, and the updates already run are kept as a model version.
TEST_F(LongTrainTest, AClientThatGivesUpStopsItAndKeepsTheUpdatesRun) {
  client::ClientOptions impatient;
  impatient.long_call_deadline = std::chrono::milliseconds(1500);
  auto abandoned = Connect(impatient)->Train("long", 100000);
  ASSERT_FALSE(abandoned.ok());
  EXPECT_EQ(abandoned.error().code, grpc::StatusCode::DEADLINE_EXCEEDED)
      << abandoned.error().ToString();
  client::ClientOptions patient;
  patient.long_call_deadline = std::chrono::seconds(20);
  auto next = Connect(patient)->Train("long", 1);
  ASSERT_TRUE(next.ok()) << next.error().ToString();
  EXPECT_EQ(next->model_version(), 2u);
  EXPECT_GT(next->metrics().updates(), 1u);
}

// A crafted checkpoint (a 1 MiB deflated tensor record declaring 1 GiB, which LibTorch allocated
// and inflated, then loaded) through ImportCheckpoint: INVALID_ARGUMENT in one line, the
// server's peak memory barely moved, the session unchanged. Stored as the session's newest
// checkpoint, the same bytes make the restarted server refuse that session (DATA_LOSS, one
// line), again without allocating what they declare.
TEST_F(ServiceTest, ACraftedCheckpointIsRefusedWithoutAllocatingWhatItDeclares) {
  constexpr int64_t kMiB = 1 << 20;
  const std::string id = CreateSession("crafted");
  auto exported = client_->ExportCheckpoint(id);
  ASSERT_TRUE(exported.ok()) << exported.error().ToString();
  auto records = ReadZip(CheckpointPayload(exported->data()));
  ZipRecord* tensor = FindRecord(records, "archive/data/0");
  ASSERT_NE(tensor, nullptr);
  *tensor = DeflatedZeros(tensor->name, 1024 * kMiB);
  v1::Checkpoint crafted;
  crafted.set_session_id(id);
  crafted.set_data(WrapCheckpoint(WriteZip(records)));
  const std::string expected_message = "checkpoint: record 'data/0' declares 1073741824 bytes";

  const int64_t first_run_peak = PeakResidentBytes(server_.pid());
  ASSERT_GT(first_run_peak, 0);
  ASSERT_TRUE(ResetPeakResident(server_.pid()));
  const int64_t before = PeakResidentBytes(server_.pid());
  auto refused = client_->ImportCheckpoint(crafted);
  EXPECT_LT(PeakResidentBytes(server_.pid()) - before, 100 * kMiB);
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.error().code, grpc::StatusCode::INVALID_ARGUMENT) << refused.error().ToString();
  EXPECT_EQ(refused.error().message.rfind(expected_message, 0), 0u) << refused.error().message;
  EXPECT_EQ(refused.error().message.find('\n'), std::string::npos) << refused.error().message;
  auto info = client_->GetModelInfo(id);
  ASSERT_TRUE(info.ok()) << info.error().ToString();
  EXPECT_EQ(info->model_version(), 0u);

  EXPECT_EQ(server_.Stop(), 0) << server_.ReadLog();
  {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open(server_.db_path().c_str(), &db), SQLITE_OK);
    sqlite3_stmt* insert = nullptr;
    ASSERT_EQ(sqlite3_prepare_v2(db,
                                 "INSERT INTO checkpoints (session_id, version, blob, size_bytes, "
                                 "metrics, created_unix_ms) VALUES (?1, 99, ?2, ?3, '{}', 0)",
                                 -1, &insert, nullptr),
              SQLITE_OK)
        << sqlite3_errmsg(db);
    sqlite3_bind_text(insert, 1, id.c_str(), -1, SQLITE_TRANSIENT);
    sqlite3_bind_blob(insert, 2, crafted.data().data(), static_cast<int>(crafted.data().size()),
                      SQLITE_TRANSIENT);
    sqlite3_bind_int64(insert, 3, static_cast<int64_t>(crafted.data().size()));
    EXPECT_EQ(sqlite3_step(insert), SQLITE_DONE) << sqlite3_errmsg(db);
    sqlite3_finalize(insert);
    sqlite3_close(db);
  }
  ASSERT_TRUE(server_.Start());
  Connect();
  auto unavailable = client_->GetModelInfo(id);  // answered once the restore has been tried
  ASSERT_FALSE(unavailable.ok());
  EXPECT_EQ(unavailable.error().code, grpc::StatusCode::DATA_LOSS)
      << unavailable.error().ToString();
  EXPECT_NE(
      unavailable.error().message.find(
          "session crafted: newest checkpoint (version 99) does not load: " + expected_message),
      std::string::npos)
      << unavailable.error().message;
  EXPECT_EQ(unavailable.error().message.find('\n'), std::string::npos);
  EXPECT_LT(PeakResidentBytes(server_.pid()), first_run_peak + 100 * kMiB);
}

}  // namespace
}  // namespace ar3l::testing

namespace ar3l::testing {
namespace {

// RelabelRewards through the real server: the rewards ComputeRewards gave at the same version
// (episode starts, t < k, a gap, a repeat, across messages), the session left alone, a newer
// version named after training, whole-call and per-item errors, and the uncertainty fields.
class RelabelTest : public ServiceTest {
 protected:
  // Three envs: two episodes, a gap, a repeated step, one joined mid-way.
  static std::vector<v1::Observation> Trajectories() {
    std::vector<v1::Observation> out;
    for (uint64_t t = 0; t < 9; ++t) out.push_back(RingObservation("a", "a1", t, int(t % 12)));
    for (uint64_t t = 0; t < 5; ++t) out.push_back(RingObservation("a", "a2", t, int(11 - t)));
    for (uint64_t t : {0, 1, 2, 6, 7, 7, 8}) out.push_back(RingObservation("b", "b1", t, int(t)));
    for (uint64_t t = 3; t < 9; ++t) out.push_back(RingObservation("c", "c1", t, int(2 * t % 12)));
    return out;
  }
  static bool Near(const client::RewardItem& a, const client::RewardItem& b, float tau) {
    constexpr float kTolerance = 1e-6f;  // the proto's
    const bool near_tau = std::fabs(a.relative_p_forward - tau) < kTolerance ||
                          std::fabs(a.relative_p_backward - tau) < kTolerance;
    return (near_tau || a.relative == b.relative) && a.model_version == b.model_version &&
           std::fabs(a.absolute - b.absolute) <= kTolerance &&
           std::fabs(a.dual - b.dual) <= kTolerance &&
           std::fabs(a.absolute_std - b.absolute_std) <= kTolerance &&
           std::fabs(a.relative_p_forward - b.relative_p_forward) <= kTolerance &&
           std::fabs(a.relative_p_backward - b.relative_p_backward) <= kTolerance &&
           std::fabs(a.relative_std_forward - b.relative_std_forward) <= kTolerance &&
           std::fabs(a.relative_std_backward - b.relative_std_backward) <= kTolerance &&
           std::fabs(a.absolute_term - b.absolute_term) <= kTolerance;
  }
  // One RelabelRewards call through the raw stub (as an independent client would make it):
  // `requests` written, the answers read and dropped, the call's status.
  grpc::Status RawRelabel(const std::vector<v1::RelabelRewardsRequest>& requests) {
    grpc::ClientContext context;
    auto stub = v1::RewardService::NewStub(
        grpc::CreateChannel(server_.address(), grpc::InsecureChannelCredentials()));
    auto call = stub->RelabelRewards(&context);
    for (const auto& request : requests) call->Write(request);
    call->WritesDone();
    v1::RelabelRewardsResponse response;
    while (call->Read(&response)) {
    }
    return call->Finish();
  }
  std::string Create(
      const std::string& id, uint32_t ensemble_size = 0,
      v1::SessionConfig::AbsoluteTerm term = v1::SessionConfig::ABSOLUTE_TERM_LEVEL) {
    v1::SessionConfig config;
    config.set_goal(kRingGoal);
    config.set_k(3);
    config.set_tau(0.5f);
    config.set_seed(11);
    config.set_ensemble_size(ensemble_size);
    config.set_pairs_per_1000_steps(0);
    config.set_updates_per_1000_steps(0);
    config.set_absolute_term(term);
    config.set_potential_gamma(0.9f);
    auto session = client_->CreateSession(id, config);
    EXPECT_TRUE(session.ok()) << session.error().ToString();
    return id;
  }
};

TEST_F(RelabelTest, EqualsComputeRewardsAtTheSameVersionAndLeavesTheSessionAlone) {
  const std::string id = Create("relabel", 0, v1::SessionConfig::ABSOLUTE_TERM_POTENTIAL);
  const std::string twin = Create("twin", 0, v1::SessionConfig::ABSOLUTE_TERM_POTENTIAL);
  const std::vector<v1::Observation> all = Trajectories();
  // Live: in requests of 1..4 observations, the envs interleaved.
  std::vector<client::RewardItem> live;
  for (size_t begin = 0, n = 1; begin < all.size(); begin += n, n = n % 4 + 1) {
    std::vector<v1::Observation> request(all.begin() + begin,
                                         all.begin() + std::min(all.size(), begin + n));
    for (const std::string& session : {id, twin}) {
      auto batch = client_->ComputeRewards(session, request);
      ASSERT_TRUE(batch.ok()) << batch.error().ToString();
      for (const auto& item : batch->items) {
        ASSERT_TRUE(item.ok()) << item.error->ToString();
        if (session == id) live.push_back(item);
      }
    }
  }
  auto before = client_->GetStats(id);
  ASSERT_TRUE(before.ok());
  for (size_t per_message : {size_t{5}, size_t{1024}}) {
    auto relabelled = client_->Relabel(id, all, std::nullopt, per_message);
    ASSERT_TRUE(relabelled.ok()) << relabelled.error().ToString();
    EXPECT_EQ(relabelled->model_version, 0u);
    ASSERT_EQ(relabelled->items.size(), all.size());
    int same_bits = 0;
    for (size_t i = 0; i < all.size(); ++i) {
      const auto& got = relabelled->items[i];
      ASSERT_TRUE(got.ok()) << i << ": " << got.error->ToString();
      EXPECT_TRUE(Near(live[i], got, 0.5f))
          << "observation " << i << " (env " << all[i].env_id() << " step " << all[i].step()
          << "): live absolute " << live[i].absolute << " relabelled " << got.absolute;
      same_bits += std::memcmp(&live[i].dual, &got.dual, sizeof(float)) == 0 ? 1 : 0;
    }
    std::printf("relabel, %zu per message: %d of %zu duals bitwise equal to live\n", per_message,
                same_bits, all.size());
    EXPECT_EQ(relabelled->items[0].relative, 0.0f);       // an episode's first frame
    EXPECT_EQ(relabelled->items[0].absolute_term, 0.0f);  // no previous frame to shape with
  }
  auto after = client_->GetStats(id);
  ASSERT_TRUE(after.ok());
  EXPECT_EQ(after->counters().frames(), before->counters().frames());
  EXPECT_EQ(after->counters().env_steps(), before->counters().env_steps());
  EXPECT_EQ(after->replay().frames(), before->replay().frames());
  EXPECT_EQ(after->counters().queries_sampled(), before->counters().queries_sampled());
  EXPECT_EQ(after->counters().relabel_calls(), 2u);
  EXPECT_EQ(after->counters().relabel_frames(), 2 * all.size());
  // The next live steps continue the live history exactly as in the twin that was never
  // relabelled.
  std::vector<v1::Observation> next = {RingObservation("a", "a2", 5, 6),
                                       RingObservation("b", "b1", 9, 9)};
  auto a = client_->ComputeRewards(id, next);
  auto b = client_->ComputeRewards(twin, next);
  ASSERT_TRUE(a.ok() && b.ok());
  for (size_t i = 0; i < next.size(); ++i) {
    EXPECT_EQ(a->items[i].dual, b->items[i].dual) << i;
    EXPECT_EQ(a->items[i].relative, b->items[i].relative) << i;
    EXPECT_EQ(a->items[i].absolute_term, b->items[i].absolute_term) << i;
  }

  // After training, the relabel names the newer version and its rewards differ.
  std::vector<client::PairLabel> labels;
  for (int p = 0; p < 24; ++p) {
    v1::Observation x = RingObservation("x", "x", 0, p % 12),
                    y = RingObservation("x", "x", 0, (p + 1) % 12);
    client::PairLabel label;
    label.session_id = id;
    label.first = x.frame();
    label.second = y.frame();
    label.label = RingWorldLabel(p % 12, (p + 1) % 12);
    labels.push_back(label);
  }
  auto outcomes = client_->IngestLabels(labels);
  ASSERT_TRUE(outcomes.ok());
  auto trained = client_->Train(id, 20);
  ASSERT_TRUE(trained.ok()) << trained.error().ToString();
  ASSERT_GE(trained->model_version(), 1u);
  auto newer = client_->Relabel(id, all, trained->model_version());
  ASSERT_TRUE(newer.ok()) << newer.error().ToString();
  EXPECT_EQ(newer->model_version, trained->model_version());
  int changed = 0;
  for (size_t i = 0; i < all.size(); ++i) {
    EXPECT_EQ(newer->items[i].model_version, trained->model_version());
    changed += newer->items[i].absolute != live[i].absolute ? 1 : 0;
  }
  EXPECT_GT(changed, static_cast<int>(all.size()) / 2);
}

TEST_F(RelabelTest, BadInputGetsTheDocumentedCodes) {
  const std::string id = Create("bad");
  const std::vector<v1::Observation> one = {RingObservation("a", "e", 0, 0)};
  auto unknown = client_->Relabel("no-such-session", one);
  ASSERT_FALSE(unknown.ok());
  EXPECT_EQ(unknown.error().code, grpc::StatusCode::NOT_FOUND);
  auto empty_id = client_->Relabel("", one);
  ASSERT_FALSE(empty_id.ok());
  EXPECT_EQ(empty_id.error().code, grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(empty_id.error().message.find("requests[0].session_id"), std::string::npos)
      << empty_id.error().message;
  auto too_new = client_->Relabel(id, one, 5);
  ASSERT_FALSE(too_new.ok());
  EXPECT_EQ(too_new.error().code, grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_NE(too_new.error().message.find("min_model_version: 5 is above"), std::string::npos)
      << too_new.error().message;
  std::vector<v1::Observation> many(4097, RingObservation("a", "e", 0, 0));
  auto split = client_->Relabel(id, many);  // the client splits it into messages of 1024
  EXPECT_TRUE(split.ok()) << split.error().ToString();
  {
    // A message over the limit, written by hand (as an independent client could).
    v1::RelabelRewardsRequest request;
    request.set_session_id(id);
    v1::Observation tiny;  // 1 x 1 frames keep the message under the size limit
    tiny.set_env_id("a");
    tiny.mutable_frame()->set_encoding(v1::Image::RAW_RGB8);
    tiny.mutable_frame()->set_data(std::string(3, '\x40'));
    tiny.mutable_frame()->set_width(1);
    tiny.mutable_frame()->set_height(1);
    for (int i = 0; i < 4097; ++i) *request.add_observations() = tiny;
    const grpc::Status status = RawRelabel({request});
    EXPECT_EQ(status.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
    EXPECT_NE(status.error_message().find("requests[0].observations: 4097 in one message"),
              std::string::npos)
        << status.error_message();
  }
  // A later message naming another session, and one setting min_model_version.
  for (int variant = 0; variant < 2; ++variant) {
    v1::RelabelRewardsRequest first;
    first.set_session_id(id);
    *first.add_observations() = RingObservation("a", "e", 0, 0);
    v1::RelabelRewardsRequest second;
    if (variant == 0) second.set_session_id("other");
    if (variant == 1) second.set_min_model_version(0);
    const grpc::Status status = RawRelabel({first, second});
    EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << variant;
    EXPECT_NE(status.error_message().find(variant == 0 ? "requests[1].session_id"
                                                       : "requests[1].min_model_version"),
              std::string::npos)
        << status.error_message();
  }
  // Per item: a step back, garbage data, a frame of another size (accepted: resized), a PNG.
  std::vector<v1::Observation> mixed = {
      RingObservation("a", "e", 0, 0), RingObservation("a", "e", 4, 1),
      RingObservation("a", "e", 2, 2), RingObservation("b", "e", 0, 3),
      RingObservation("c", "e", 0, 4), RingObservation("d", "e", 0, 5)};
  mixed[3].mutable_frame()->set_data("garbage");
  mixed[4].mutable_frame()->set_width(42);  // 42 x 168 x 3 bytes: the same byte count, other size
  mixed[4].mutable_frame()->set_height(168);
  mixed[5].mutable_frame()->set_encoding(v1::Image::PNG);
  mixed[5].mutable_frame()->set_data(RingPng(5));
  mixed[5].mutable_frame()->set_width(0);
  mixed[5].mutable_frame()->set_height(0);
  auto result = client_->Relabel(id, mixed);
  ASSERT_TRUE(result.ok()) << result.error().ToString();
  ASSERT_EQ(result->items.size(), mixed.size());
  EXPECT_TRUE(result->items[0].ok() && result->items[1].ok());
  ASSERT_FALSE(result->items[2].ok());
  EXPECT_EQ(result->items[2].error->code, grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(result->items[2].error->message.find("observations[2].step: step 2"), std::string::npos)
      << result->items[2].error->message;
  ASSERT_FALSE(result->items[3].ok());
  EXPECT_NE(result->items[3].error->message.find("observations[3].frame"), std::string::npos)
      << result->items[3].error->message;
  EXPECT_TRUE(result->items[4].ok()) << result->items[4].error->ToString();
  EXPECT_TRUE(result->items[5].ok()) << result->items[5].error->ToString();
  // The server is up, the session untouched by all of it.
  auto stats = client_->GetStats(id);
  ASSERT_TRUE(stats.ok());
  EXPECT_EQ(stats->counters().frames(), 0u);
  EXPECT_EQ(stats->counters().relabel_frame_errors(), 2u);
  EXPECT_EQ(stats->counters().relabel_frames(),
            4097u + 2u + 4u);  // split, two first messages, mixed
  auto live = client_->ComputeRewards(id, one);
  ASSERT_TRUE(live.ok());
  EXPECT_TRUE(live->items[0].ok());
}

// As for StreamRewards: a message that does not parse ends the call INVALID_ARGUMENT (it once
// looked like the client's half-close: OK, with fewer responses than messages).
TEST_F(RelabelTest, AnUnparseableMessageEndsTheCallWithAnError) {
  const std::string id = Create("relabel-raw");
  auto request = [&](uint64_t request_id, bool first) {
    v1::RelabelRewardsRequest r;
    if (first) r.set_session_id(id);
    r.set_request_id(request_id);
    *r.add_observations() = RingObservation("e", "0", request_id, request_id);
    return r.SerializeAsString();
  };
  const std::string unparseable = std::string("\x0a\x10", 2) + "short";  // 16 bytes claimed, 5
  v1::RelabelRewardsRequest check;
  ASSERT_FALSE(check.ParseFromString(unparseable));
  const std::string method = "/ar3l.v1.RewardService/RelabelRewards";

  const auto fine = RawBidiCall<v1::RelabelRewardsResponse>(server_.address(), method,
                                                            {request(0, true), request(1, false)});
  EXPECT_TRUE(fine.status.ok()) << fine.status.error_message();
  ASSERT_EQ(fine.answers.size(), 2u);

  const auto broken = RawBidiCall<v1::RelabelRewardsResponse>(
      server_.address(), method, {request(0, true), unparseable, request(2, false)});
  EXPECT_EQ(broken.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT)
      << broken.status.error_message();
  EXPECT_NE(broken.status.error_message().find("requests[1]"), std::string::npos)
      << broken.status.error_message();
  ASSERT_EQ(broken.answers.size(), 1u);
  EXPECT_EQ(broken.answers[0].request_id(), 0u);
}

TEST_F(RelabelTest, UncertaintyIsZeroForOneMemberPositiveForSeveralAndAlwaysFinite) {
  const std::string single = Create("single", 1);
  const std::string several = Create("several", 3);
  const std::vector<v1::Observation> all = Trajectories();
  for (const std::string& id : {single, several}) {
    auto batch = client_->ComputeRewards(id, all);
    ASSERT_TRUE(batch.ok());
    float largest = 0;
    for (const auto& item : batch->items) {
      ASSERT_TRUE(item.ok());
      for (float v : {item.absolute_std, item.relative_std_forward, item.relative_std_backward,
                      item.relative_p_forward, item.relative_p_backward}) {
        EXPECT_TRUE(std::isfinite(v));
        EXPECT_GE(v, 0.0f);
      }
      largest = std::max(
          {largest, item.absolute_std, item.relative_std_forward, item.relative_std_backward});
    }
    if (id == single) {
      EXPECT_EQ(largest, 0.0f);
    } else {
      EXPECT_GT(largest, 0.0f);
    }
  }
}

}  // namespace
}  // namespace ar3l::testing

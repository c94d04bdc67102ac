// SIGTERM racing calls of every kind against the real server: a call that shutdown refuses or
// cuts short must end UNAVAILABLE ("server is shutting down"; clients retry elsewhere), never
// CANCELLED, which clients take for their own cancellation and do not retry.
#include <grpcpp/create_channel.h>
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <map>
#include <mutex>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "ar3l/v1/reward_service.grpc.pb.h"
#include "common/image.h"
#include "tests/client/server_process.h"
#include "tests/client/test_frames.h"

namespace ar3l::testing {
namespace {

using Stub = v1::RewardService::Stub;

// Every non-OK status the callers saw, by code, with one message per code and kind of call.
class Outcomes {
 public:
  void Add(const std::string& call, const grpc::Status& status) {
    if (status.ok()) return;
    std::lock_guard<std::mutex> lock(mutex_);
    ++counts_[status.error_code()];
    if (status.error_code() == grpc::StatusCode::UNAVAILABLE &&
        status.error_message().find("shutting down") == std::string::npos &&
        !ServerGone(status.error_message())) {
      ++unavailable_without_message_;
    }
    messages_.emplace(std::make_pair(status.error_code(), call), status.error_message());
  }
  int Count(grpc::StatusCode code) const {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = counts_.find(code);
    return it == counts_.end() ? 0 : it->second;
  }
  // UNAVAILABLE statuses of the server's own that do not say it is shutting down (gRPC's
  // "Cancelling all calls" once cut streams ended so).
  int UnavailableWithoutOurMessage() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return unavailable_without_message_;
  }
  int NotUnavailable() const {
    std::lock_guard<std::mutex> lock(mutex_);
    int n = 0;
    for (const auto& [code, count] : counts_)
      n += code == grpc::StatusCode::UNAVAILABLE ? 0 : count;
    return n;
  }
  std::string Describe() const {
    std::lock_guard<std::mutex> lock(mutex_);
    std::string out;
    for (const auto& [code, count] : counts_)
      out += std::to_string(code) + " x" + std::to_string(count) + "; ";
    for (const auto& [key, message] : messages_) {
      out += "\n  code " + std::to_string(key.first) + " " + key.second + ": " + message;
    }
    return out;
  }

 private:
  // A call made once the server has closed its port or connection.
  static bool ServerGone(const std::string& message) {
    for (const char* part : {"failed to connect", "Connection refused", "Socket closed"}) {
      if (message.find(part) != std::string::npos) return true;
    }
    return false;
  }

  mutable std::mutex mutex_;
  int unavailable_without_message_ = 0;
  std::map<grpc::StatusCode, int> counts_;
  std::map<std::pair<grpc::StatusCode, std::string>, std::string> messages_;
};

std::unique_ptr<Stub> NewStub(const std::string& address) {
  // One channel (one connection) per caller, as separate clients would have.
  grpc::ChannelArguments args;
  args.SetInt("grpc.use_local_subchannel_pool", 1);
  return v1::RewardService::NewStub(
      grpc::CreateCustomChannel(address, grpc::InsecureChannelCredentials(), args));
}

void Deadline(grpc::ClientContext* context) {
  context->set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
}

v1::ComputeRewardsRequest Request(const std::string& session, const std::string& env,
                                  uint64_t step) {
  v1::ComputeRewardsRequest request;
  request.set_session_id(session);
  request.set_request_id(step);
  *request.add_observations() = RingObservation(env, "0", step, static_cast<int>(step % 12));
  return request;
}

// Repeated unary calls of one kind until one fails (the server shut down).
void UnaryLoop(const std::string& address, const std::string& session, int kind,
               Outcomes* outcomes) {
  auto stub = NewStub(address);
  for (uint64_t step = 0;; ++step) {
    grpc::ClientContext context;
    Deadline(&context);
    grpc::Status status;
    std::string name;
    switch (kind % 4) {
      case 0: {
        name = "ComputeRewards";
        v1::ComputeRewardsResponse response;
        status = stub->ComputeRewards(&context, Request(session, "u" + std::to_string(kind), step),
                                      &response);
        break;
      }
      case 1: {
        name = "GetStats";
        v1::GetStatsRequest request;
        request.set_session_id(session);
        v1::Stats response;
        status = stub->GetStats(&context, request, &response);
        break;
      }
      case 2: {
        name = "IngestLabels";
        v1::IngestLabelsRequest request;
        v1::LabelRecord* label = request.add_labels();
        label->set_label(1);
        v1::InlinePair* pair = label->mutable_inline_pair();
        pair->set_session_id(session);
        *pair->mutable_first() = RingObservation("x", "0", 0, int(step % 12)).frame();
        *pair->mutable_second() = RingObservation("x", "0", 0, int((step + 1) % 12)).frame();
        v1::IngestLabelsResponse response;
        status = stub->IngestLabels(&context, request, &response);
        break;
      }
      default: {
        name = "LeaseQueries";  // a long poll: nothing is ever pending here
        v1::LeaseQueriesRequest request;
        request.set_session_id(session);
        request.set_max_wait_ms(30000);
        v1::LeaseQueriesResponse response;
        status = stub->LeaseQueries(&context, request, &response);
        break;
      }
    }
    if (!status.ok()) {
      outcomes->Add(name, status);
      return;
    }
  }
}

// One StreamRewards call stepping until the server ends it; `idle` sends one request and then
// waits (an idle stream the shutdown has to end).
void StreamLoop(const std::string& address, const std::string& session, int id, bool idle,
                Outcomes* outcomes) {
  auto stub = NewStub(address);
  grpc::ClientContext context;
  Deadline(&context);
  auto stream = stub->StreamRewards(&context);
  v1::ComputeRewardsResponse response;
  for (uint64_t step = 0;; ++step) {
    if (idle && step == 1) break;
    if (!stream->Write(Request(session, "s" + std::to_string(id), step))) break;
    if (!stream->Read(&response)) break;
    if (response.has_error()) {  // shutdown answers requests still arriving UNAVAILABLE
      outcomes->Add(idle ? "StreamRewards(idle) response" : "StreamRewards response",
                    grpc::Status(static_cast<grpc::StatusCode>(response.error().code()),
                                 response.error().message()));
    }
  }
  while (stream->Read(&response)) {
  }
  outcomes->Add(idle ? "StreamRewards(idle)" : "StreamRewards", stream->Finish());
}

// One RelabelRewards call relabelling until the server ends it.
void RelabelLoop(const std::string& address, const std::string& session, Outcomes* outcomes) {
  auto stub = NewStub(address);
  grpc::ClientContext context;
  Deadline(&context);
  auto stream = stub->RelabelRewards(&context);
  v1::RelabelRewardsResponse response;
  for (uint64_t step = 0;; ++step) {
    v1::RelabelRewardsRequest request;
    if (step == 0) request.set_session_id(session);
    *request.add_observations() = RingObservation("r", "0", step, static_cast<int>(step % 12));
    if (!stream->Write(request)) break;
    if (!stream->Read(&response)) break;
  }
  while (stream->Read(&response)) {
  }
  outcomes->Add("RelabelRewards", stream->Finish());
}

TEST(ShutdownTest, CallsRacingSigtermEndUnavailableNeverCancelled) {
  constexpr int kRounds = 12;
  std::mt19937 rng(20240611);
  Outcomes outcomes;
  ServerProcess server;
  for (int round = 0; round < kRounds; ++round) {
    ASSERT_TRUE(server.Start());
    const std::string address = server.address();
    const std::string session = "race";
    if (round == 0) {
      auto stub = NewStub(address);
      grpc::ClientContext context;
      v1::CreateSessionRequest request;
      request.set_session_id(session);
      request.mutable_config()->set_goal(kRingGoal);
      request.mutable_config()->set_k(1);
      request.mutable_config()->set_seed(3);
      request.mutable_config()->set_pairs_per_1000_steps(0);
      request.mutable_config()->set_updates_per_1000_steps(0);
      v1::Session created;
      const grpc::Status status = stub->CreateSession(&context, request, &created);
      ASSERT_TRUE(status.ok()) << status.error_message();
    }
    std::vector<std::thread> callers;
    for (int kind = 0; kind < 8; ++kind) {
      callers.emplace_back(UnaryLoop, address, session, kind, &outcomes);
    }
    for (int id = 0; id < 3; ++id) {
      callers.emplace_back(StreamLoop, address, session, id, /*idle=*/id == 2, &outcomes);
    }
    callers.emplace_back(RelabelLoop, address, session, &outcomes);
    // SIGTERM at a different moment of the traffic each round.
    std::this_thread::sleep_for(std::chrono::milliseconds(300 + rng() % 400));
    EXPECT_EQ(server.Stop(), 0) << server.ReadLog();
    for (auto& caller : callers) caller.join();
  }
  std::printf("codes after %d SIGTERMs: %s\n", kRounds, outcomes.Describe().c_str());
  EXPECT_EQ(outcomes.Count(grpc::StatusCode::CANCELLED), 0) << outcomes.Describe();
  EXPECT_EQ(outcomes.NotUnavailable(), 0) << outcomes.Describe();
  EXPECT_EQ(outcomes.UnavailableWithoutOurMessage(), 0) << outcomes.Describe();
}

// A call still being worked on when the grace period ends is cut short UNAVAILABLE "server is
// shutting down" too (it ended with gRPC's "Cancelling all calls"), and the server still stops
// cleanly once the work is done.
TEST(ShutdownTest, ACallCutShortAtTheGraceDeadlineEndsUnavailable) {
  ServerProcessOptions options;
  options.extra_args = {"--shutdown-grace-seconds", "1"};
  ServerProcess server(options);
  ASSERT_TRUE(server.Start());
  auto stub = NewStub(server.address());
  {
    grpc::ClientContext context;
    v1::CreateSessionRequest request;
    request.set_session_id("slow");
    request.mutable_config()->set_goal(kRingGoal);
    request.mutable_config()->set_pairs_per_1000_steps(0);
    v1::Session created;
    const grpc::Status status = stub->CreateSession(&context, request, &created);
    ASSERT_TRUE(status.ok()) << status.error_message();
  }
  // Frames that take long to decode: 4096 x 4096 PNGs, small on the wire.
  const cv::Mat big(4096, 4096, CV_8UC3, cv::Scalar(30, 60, 90));
  auto png = EncodeRgb(big, ImageEncoding::kPng);
  ASSERT_TRUE(png.ok()) << png.status().ToString();
  v1::ComputeRewardsRequest request;
  request.set_session_id("slow");
  for (int i = 0; i < 12; ++i) {  // ~0.4 s each on an idle core
    v1::Observation* obs = request.add_observations();
    obs->set_env_id("e" + std::to_string(i));
    obs->mutable_frame()->set_encoding(v1::Image::PNG);
    obs->mutable_frame()->set_data(*png);
  }
  grpc::Status status;
  std::thread caller([&] {
    grpc::ClientContext context;
    Deadline(&context);
    v1::ComputeRewardsResponse response;
    status = stub->ComputeRewards(&context, request, &response);
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(300));  // the call is being worked on
  const auto sigterm = std::chrono::steady_clock::now();
  int exit_code = -1;
  std::thread stopper([&] { exit_code = server.Stop(std::chrono::seconds(120)); });
  caller.join();
  const double answered_after =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - sigterm).count();
  stopper.join();
  EXPECT_EQ(status.error_code(), grpc::StatusCode::UNAVAILABLE) << status.error_message();
  EXPECT_EQ(status.error_message(), "server is shutting down");
  EXPECT_LT(answered_after, 5.0);  // at the grace deadline, not when the work is done
  EXPECT_EQ(exit_code, 0) << server.ReadLog();
  EXPECT_NE(server.ReadLog().find("shutdown_grace_expired"), std::string::npos)
      << "the call finished within the grace period: make it slower\n"
      << server.ReadLog();
}

}  // namespace
}  // namespace ar3l::testing

// Parts of the C++ client that need no server: results, frames, option checks.
#include <gtest/gtest.h>

#include <string>

#include "clients/cpp/reward_client.h"

namespace ar3l::client {
namespace {

TEST(ResultTest, HoldsAValueOrAnError) {
  Result<int> value = 3;
  ASSERT_TRUE(value.ok());
  EXPECT_EQ(*value, 3);
  EXPECT_EQ(value.error().code, grpc::StatusCode::OK);

  Result<int> error = Error{grpc::StatusCode::NOT_FOUND, "session \"x\" not found"};
  ASSERT_FALSE(error.ok());
  EXPECT_EQ(error.error().ToString(), "NOT_FOUND: session \"x\" not found");
  GTEST_FLAG_SET(death_test_style, "threadsafe");  // gRPC threads may be running
  EXPECT_DEATH((void)error.value(), "NOT_FOUND");

  Result<void> done;
  EXPECT_TRUE(done.ok());
  Result<void> failed = Error{grpc::StatusCode::UNAVAILABLE, "down"};
  EXPECT_EQ(failed.error().code, grpc::StatusCode::UNAVAILABLE);
}

TEST(ResultTest, ItemErrorCodesOutsideTheCanonicalRangeAreUnknown) {
  EXPECT_EQ(Error::FromCode(3, "bad").code, grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(Error::FromCode(0, "ok?").code, grpc::StatusCode::UNKNOWN);
  EXPECT_EQ(Error::FromCode(99, "what").code, grpc::StatusCode::UNKNOWN);
  EXPECT_NE(Error::FromCode(99, "what").message.find("99"), std::string::npos);
}

TEST(ObservationTest, BuildsRawAndEncodedFrames) {
  const std::string pixels(2 * 3 * 3, '\x7f');
  v1::Observation raw = ObservationBuilder("env-1")
                            .Episode("ep")
                            .Step(5)
                            .RawRgb8(reinterpret_cast<const uint8_t*>(pixels.data()), 2, 3)
                            .GroundTruth(0.5)
                            .EnvReward(-1)
                            .Build();
  EXPECT_EQ(raw.env_id(), "env-1");
  EXPECT_EQ(raw.episode_id(), "ep");
  EXPECT_EQ(raw.step(), 5u);
  EXPECT_EQ(raw.frame().encoding(), v1::Image::RAW_RGB8);
  EXPECT_EQ(raw.frame().data(), pixels);
  EXPECT_EQ(raw.frame().width(), 2u);
  EXPECT_EQ(raw.frame().height(), 3u);
  EXPECT_DOUBLE_EQ(raw.ground_truth(), 0.5);
  EXPECT_DOUBLE_EQ(raw.env_reward(), -1);

  v1::Observation plain = ObservationBuilder("e").Encoded("\x89PNG\r\n\x1a\n....").Build();
  EXPECT_EQ(plain.frame().encoding(), v1::Image::PNG);
  EXPECT_FALSE(plain.has_ground_truth());
  EXPECT_FALSE(plain.has_env_reward());
  EXPECT_EQ(EncodedImage("\xff\xd8\xff\xe0....").encoding(), v1::Image::JPEG);
  EXPECT_EQ(EncodedImage("GIF89a").encoding(), v1::Image::ENCODING_UNSPECIFIED);
  EXPECT_EQ(EncodedImage("").encoding(), v1::Image::ENCODING_UNSPECIFIED);
}

TEST(ConnectTest, RejectsBadOptions) {
  EXPECT_EQ(RewardClient::Connect("").error().code, grpc::StatusCode::INVALID_ARGUMENT);
  ClientOptions token;
  token.bearer_token = "line\nbreak";
  EXPECT_EQ(RewardClient::Connect("127.0.0.1:1", token).error().code,
            grpc::StatusCode::INVALID_ARGUMENT);
  ClientOptions tls;
  tls.tls = TlsOptions{};
  tls.tls->client_cert_pem = "cert without key";
  EXPECT_EQ(RewardClient::Connect("127.0.0.1:1", tls).error().code,
            grpc::StatusCode::INVALID_ARGUMENT);
  ClientOptions size;
  size.max_message_bytes = 0;
  EXPECT_EQ(RewardClient::Connect("127.0.0.1:1", size).error().code,
            grpc::StatusCode::INVALID_ARGUMENT);
}

TEST(ConnectTest, NoServerIsUnavailableNotACrash) {
  ClientOptions options;
  options.default_deadline = std::chrono::milliseconds(2000);
  auto client = RewardClient::Connect("127.0.0.1:1", options);  // nothing listens on port 1
  ASSERT_TRUE(client.ok()) << client.error().ToString();
  auto health = client->HealthCheck();
  ASSERT_FALSE(health.ok());
  EXPECT_EQ(health.error().code, grpc::StatusCode::UNAVAILABLE) << health.error().ToString();

  RewardStream stream = client->OpenStream("s", std::chrono::milliseconds(2000));
  auto step = stream.Step({});
  ASSERT_FALSE(step.ok());
  EXPECT_EQ(step.error().code, grpc::StatusCode::UNAVAILABLE) << step.error().ToString();
  EXPECT_FALSE(stream.Close().ok());

  RewardStream moved = std::move(stream);
  EXPECT_EQ(stream.Step({}).error().code, grpc::StatusCode::FAILED_PRECONDITION);  // NOLINT
  EXPECT_TRUE(moved.finished());
}

}  // namespace
}  // namespace ar3l::client

// The generated ar3l.v1 code: a ComputeRewardsRequest with a raw frame survives the wire,
// `optional` scalars keep "unset" apart from "0", the services have the RPCs and streaming
// shapes clients rely on, and every message, field, enum value, service and RPC of the
// contract has a doc comment.
#include <google/protobuf/descriptor.h>
#include <google/protobuf/descriptor.pb.h>
#include <google/protobuf/util/message_differencer.h>
#include <gtest/gtest.h>

#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "ar3l/v1/common.pb.h"
#include "ar3l/v1/labeler_service.grpc.pb.h"
#include "ar3l/v1/reward_service.grpc.pb.h"

namespace {

namespace pb = google::protobuf;
using google::protobuf::util::MessageDifferencer;

template <typename Message>
Message RoundTrip(const Message& message) {
  std::string wire;
  EXPECT_TRUE(message.SerializeToString(&wire));
  Message parsed;
  EXPECT_TRUE(parsed.ParseFromString(wire));
  return parsed;
}

// A 3x2 RGB8 frame whose bytes include 0x00 and 0xff, so no string handling can cut it.
std::string RawFrame() {
  std::string pixels;
  for (int i = 0; i < 3 * 2 * 3; ++i) pixels.push_back(static_cast<char>((i * 37) & 0xff));
  pixels[0] = '\0';
  pixels[5] = static_cast<char>(0xff);
  return pixels;
}

TEST(ProtoTest, ComputeRewardsRequestWithRawFrameRoundTrips) {
  ar3l::v1::ComputeRewardsRequest request;
  request.set_session_id("cartpole-1");
  request.set_request_id(0xfedcba9876543210ull);
  for (int env = 0; env < 2; ++env) {
    ar3l::v1::Observation* obs = request.add_observations();
    obs->set_env_id(std::to_string(env));
    obs->set_episode_id("ep-7");
    obs->set_step(41 + env);
    ar3l::v1::Image* frame = obs->mutable_frame();
    frame->set_encoding(ar3l::v1::Image::RAW_RGB8);
    frame->set_width(3);
    frame->set_height(2);
    frame->set_data(RawFrame());
  }
  request.mutable_observations(1)->set_ground_truth(0.25);
  request.mutable_observations(1)->set_env_reward(-1.5);

  const ar3l::v1::ComputeRewardsRequest parsed = RoundTrip(request);
  EXPECT_TRUE(MessageDifferencer::Equals(request, parsed));
  ASSERT_EQ(parsed.observations_size(), 2);
  const ar3l::v1::Image& frame = parsed.observations(0).frame();
  EXPECT_EQ(frame.encoding(), ar3l::v1::Image::RAW_RGB8);
  EXPECT_EQ(frame.data().size(), size_t{frame.width()} * frame.height() * 3);
  EXPECT_EQ(frame.data(), RawFrame());
  EXPECT_EQ(parsed.request_id(), 0xfedcba9876543210ull);
  EXPECT_FALSE(parsed.observations(0).has_ground_truth());
  EXPECT_FALSE(parsed.observations(0).has_env_reward());
  EXPECT_TRUE(parsed.observations(1).has_ground_truth());
  EXPECT_DOUBLE_EQ(parsed.observations(1).ground_truth(), 0.25);
  EXPECT_DOUBLE_EQ(parsed.observations(1).env_reward(), -1.5);
}

TEST(ProtoTest, OptionalScalarsKeepUnsetApartFromZero) {
  ar3l::v1::Observation unset;
  ar3l::v1::Observation zero;
  zero.set_ground_truth(0.0);
  zero.set_env_reward(0.0);
  // An explicit 0 is written to the wire; an unset field is not.
  EXPECT_EQ(unset.ByteSizeLong(), 0u);
  EXPECT_GT(zero.ByteSizeLong(), 0u);
  const ar3l::v1::Observation zero_parsed = RoundTrip(zero);
  EXPECT_TRUE(zero_parsed.has_ground_truth());
  EXPECT_TRUE(zero_parsed.has_env_reward());
  EXPECT_EQ(zero_parsed.ground_truth(), 0.0);
  const ar3l::v1::Observation unset_parsed = RoundTrip(unset);
  EXPECT_FALSE(unset_parsed.has_ground_truth());
  EXPECT_FALSE(unset_parsed.has_env_reward());

  // alpha = 0 (relative only), tau, seed = 0 and "no sampling" must survive as set values.
  ar3l::v1::SessionConfig config;
  config.set_goal("Keep moving clockwise around the ring.");
  config.set_alpha(0.0f);
  config.set_seed(0);
  config.set_pairs_per_1000_steps(0);
  config.set_query_image_max_side(0);
  config.set_k(0);  // plain proto3 scalar: 0 means "default" and is not on the wire
  const ar3l::v1::SessionConfig parsed = RoundTrip(config);
  EXPECT_TRUE(parsed.has_alpha());
  EXPECT_EQ(parsed.alpha(), 0.0f);
  EXPECT_TRUE(parsed.has_seed());
  EXPECT_TRUE(parsed.has_pairs_per_1000_steps());
  EXPECT_TRUE(parsed.has_query_image_max_side());
  EXPECT_FALSE(parsed.has_tau());
  EXPECT_FALSE(parsed.has_updates_per_1000_steps());
  EXPECT_FALSE(
      parsed.GetReflection()->HasField(parsed, parsed.GetDescriptor()->FindFieldByName("k")));
  ar3l::v1::SessionConfig cleared = parsed;
  cleared.clear_alpha();
  EXPECT_FALSE(cleared.has_alpha());

  // A label of 0 ("first better") is a value, not a missing label.
  ar3l::v1::LabelRecord label;
  label.set_query_id(17);
  EXPECT_FALSE(RoundTrip(label).has_label());
  label.set_label(0);
  const ar3l::v1::LabelRecord label_parsed = RoundTrip(label);
  EXPECT_TRUE(label_parsed.has_label());
  EXPECT_EQ(label_parsed.label(), 0);
  EXPECT_EQ(label_parsed.target_case(), ar3l::v1::LabelRecord::kQueryId);
}

TEST(ProtoTest, ResponseItemsCarryRewardOrError) {
  ar3l::v1::ComputeRewardsResponse response;
  response.set_request_id(9);
  ar3l::v1::Reward* reward = response.add_items()->mutable_reward();
  reward->set_absolute(-0.5f);
  reward->set_relative(1.0f);
  reward->set_dual(0.25f);
  reward->set_model_version(3);
  ar3l::v1::ItemError* error = response.add_items()->mutable_error();
  error->set_code(3);  // google.rpc.Code INVALID_ARGUMENT
  error->set_message("observations[1].frame: image data is empty");
  const ar3l::v1::ComputeRewardsResponse parsed = RoundTrip(response);
  ASSERT_EQ(parsed.items_size(), 2);
  EXPECT_EQ(parsed.items(0).result_case(), ar3l::v1::ComputeRewardsResponse::Item::kReward);
  EXPECT_EQ(parsed.items(1).result_case(), ar3l::v1::ComputeRewardsResponse::Item::kError);
  EXPECT_EQ(parsed.items(1).error().code(), static_cast<int>(grpc::StatusCode::INVALID_ARGUMENT));
  EXPECT_FALSE(parsed.has_error());
}

// Name, client streaming, server streaming.
struct Rpc {
  std::string name;
  bool client_streaming;
  bool server_streaming;
};

void ExpectMethods(const pb::ServiceDescriptor* service, const std::vector<Rpc>& expected) {
  ASSERT_NE(service, nullptr);
  ASSERT_EQ(service->method_count(), static_cast<int>(expected.size()));
  for (int i = 0; i < service->method_count(); ++i) {
    const pb::MethodDescriptor* method = service->method(i);
    SCOPED_TRACE(method->full_name());
    EXPECT_EQ(method->name(), expected[i].name);
    EXPECT_EQ(method->client_streaming(), expected[i].client_streaming);
    EXPECT_EQ(method->server_streaming(), expected[i].server_streaming);
  }
}

TEST(ProtoTest, ServicesHaveTheContractRpcs) {
  // Through a message of each file: that also links the file's descriptor in from the static
  // library (a name lookup in the generated pool would not).
  const pb::FileDescriptor* reward_file = ar3l::v1::Session::descriptor()->file();
  const pb::FileDescriptor* labeler_file = ar3l::v1::LabelPairRequest::descriptor()->file();
  ExpectMethods(reward_file->FindServiceByName("RewardService"),
                {{"CreateSession", false, false},
                 {"GetSession", false, false},
                 {"ListSessions", false, false},
                 {"DeleteSession", false, false},
                 {"ComputeRewards", false, false},
                 {"StreamRewards", true, true},
                 {"LeaseQueries", false, false},
                 {"IngestLabels", false, false},
                 {"FailQueries", false, false},
                 {"GetModelInfo", false, false},
                 {"Train", false, false},
                 {"ExportCheckpoint", false, false},
                 {"ImportCheckpoint", false, false},
                 {"RelabelRewards", true, true},
                 {"GetStats", false, false}});
  ExpectMethods(labeler_file->FindServiceByName("LabelerService"),
                {{"LabelPair", false, false}, {"GetLabelerStats", false, false}});
  // The generated stubs exist with the expected signatures (compile-time check).
  using Stub = ar3l::v1::RewardService::Stub;
  using StreamReaderWriter = std::unique_ptr<
      grpc::ClientReaderWriter<ar3l::v1::ComputeRewardsRequest, ar3l::v1::ComputeRewardsResponse>>;
  static_assert(std::is_same_v<decltype(std::declval<Stub&>().StreamRewards(
                                   std::declval<grpc::ClientContext*>())),
                               StreamReaderWriter>);
  static_assert(std::is_base_of_v<grpc::Service, ar3l::v1::LabelerService::Service>);
  EXPECT_STREQ(ar3l::v1::RewardService::service_full_name(), "ar3l.v1.RewardService");
  EXPECT_STREQ(ar3l::v1::LabelerService::service_full_name(), "ar3l.v1.LabelerService");
}

// ---- every element documented ---------------------------------------------------------------

class DocCommentTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::ifstream in(AR3L_PROTO_DESCRIPTOR_SET, std::ios::binary);
    ASSERT_TRUE(in) << "cannot open " << AR3L_PROTO_DESCRIPTOR_SET;
    std::stringstream bytes;
    bytes << in.rdbuf();
    pb::FileDescriptorSet set;
    ASSERT_TRUE(set.ParseFromString(bytes.str()));
    for (const pb::FileDescriptorProto& file : set.file()) {
      ASSERT_TRUE(file.has_source_code_info()) << file.name() << " has no source info";
      const pb::FileDescriptor* built = pool_.BuildFile(file);
      ASSERT_NE(built, nullptr) << file.name();
      if (file.package() == "ar3l.v1") files_.push_back(built);
    }
  }

  // Records `what` when it has no leading comment (trailing comments do not count: the doc
  // generator reads leading ones).
  template <typename Descriptor>
  void Check(const Descriptor* d) {
    pb::SourceLocation location;
    if (!d->GetSourceLocation(&location) ||
        location.leading_comments.find_first_not_of(" \n\t") == std::string::npos) {
      undocumented_.push_back(d->full_name());
    }
  }

  void CheckEnum(const pb::EnumDescriptor* e) {
    Check(e);
    for (int i = 0; i < e->value_count(); ++i) Check(e->value(i));
  }

  void CheckMessage(const pb::Descriptor* m) {
    Check(m);
    for (int i = 0; i < m->field_count(); ++i) Check(m->field(i));
    for (int i = 0; i < m->oneof_decl_count(); ++i) {
      if (!m->oneof_decl(i)->is_synthetic()) Check(m->oneof_decl(i));  // not `optional`'s
    }
    for (int i = 0; i < m->nested_type_count(); ++i) CheckMessage(m->nested_type(i));
    for (int i = 0; i < m->enum_type_count(); ++i) CheckEnum(m->enum_type(i));
  }

  pb::DescriptorPool pool_;
  std::vector<const pb::FileDescriptor*> files_;
  std::vector<std::string> undocumented_;
};

TEST_F(DocCommentTest, EveryElementHasALeadingComment) {
  ASSERT_EQ(files_.size(), 3u);
  int messages = 0;
  for (const pb::FileDescriptor* file : files_) {
    for (int i = 0; i < file->message_type_count(); ++i, ++messages) {
      CheckMessage(file->message_type(i));
    }
    for (int i = 0; i < file->enum_type_count(); ++i) CheckEnum(file->enum_type(i));
    for (int i = 0; i < file->service_count(); ++i) {
      const pb::ServiceDescriptor* service = file->service(i);
      Check(service);
      for (int j = 0; j < service->method_count(); ++j) Check(service->method(j));
    }
  }
  EXPECT_GT(messages, 30);
  std::string list;
  for (const std::string& name : undocumented_) list += "\n  " + name;
  EXPECT_TRUE(undocumented_.empty()) << "elements without a doc comment:" << list;
}

// Every RPC documents the gRPC status codes it returns.
TEST_F(DocCommentTest, EveryRpcListsItsErrors) {
  for (const pb::FileDescriptor* file : files_) {
    for (int i = 0; i < file->service_count(); ++i) {
      for (int j = 0; j < file->service(i)->method_count(); ++j) {
        const pb::MethodDescriptor* method = file->service(i)->method(j);
        pb::SourceLocation location;
        ASSERT_TRUE(method->GetSourceLocation(&location)) << method->full_name();
        EXPECT_NE(location.leading_comments.find("Errors"), std::string::npos)
            << method->full_name() << " does not document its errors";
      }
    }
  }
}

}  // namespace

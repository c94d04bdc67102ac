// The server's conversions (services/reward/server/convert.h) without a server: the names of
// item errors, the counters and the label outcomes.
#include "services/reward/server/convert.h"

#include <google/protobuf/descriptor.h>
#include <gtest/gtest.h>

#include <string>
#include <vector>

namespace ar3l::reward::server {
namespace {

TEST(ConvertTest, ItemReasonJoinsAFieldPathWithADot) {
  EXPECT_EQ(ItemReason("labels[3]", "label: missing"), "labels[3].label: missing");
  EXPECT_EQ(ItemReason("labels[3]", "inline_pair.first.encoding: must be RAW_RGB8, PNG or JPEG"),
            "labels[3].inline_pair.first.encoding: must be RAW_RGB8, PNG or JPEG");
  EXPECT_EQ(ItemReason("labels[3]", "unknown query id 7"), "labels[3]: unknown query id 7");
  EXPECT_EQ(ItemReason("labels[3]", "set query_id or inline_pair"),
            "labels[3]: set query_id or inline_pair");
}

TEST(ConvertTest, SubmissionErrorsNameTheFieldOnceAndTheItemWhenAsked) {
  v1::LabelRecord missing;
  missing.set_query_id(7);
  EXPECT_EQ(SubmissionFromProto(missing).status().message(), "label: missing");
  EXPECT_EQ(SubmissionFromProto(missing, "labels[3]").status().message(),
            "labels[3].label: missing");

  v1::LabelRecord no_target;
  no_target.set_label(1);
  EXPECT_EQ(SubmissionFromProto(no_target, "labels[0]").status().message(),
            "labels[0]: set query_id or inline_pair");

  v1::LabelRecord bad_frame;
  bad_frame.set_label(1);
  bad_frame.mutable_inline_pair()->set_session_id("s");
  bad_frame.mutable_inline_pair()->mutable_first()->set_encoding(v1::Image::PNG);
  const StatusOr<storage::LabelSubmission> bad = SubmissionFromProto(bad_frame, "labels[2]");
  EXPECT_EQ(bad.status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(bad.status().message(),
            "labels[2].inline_pair.second.encoding: must be RAW_RGB8, PNG or JPEG");
}

TEST(ConvertTest, ObservationErrorsGetTheirPlaceInFrontOnce) {
  google::protobuf::RepeatedPtrField<v1::Observation> observations;
  v1::Observation* good = observations.Add();
  good->mutable_frame()->set_encoding(v1::Image::RAW_RGB8);
  good->mutable_frame()->set_width(1);
  good->mutable_frame()->set_height(1);
  good->mutable_frame()->set_data(std::string(3, '\0'));
  observations.Add()->set_ground_truth(std::nan(""));
  observations.Add()->mutable_frame();  // no encoding
  v1::Observation* engine_error = observations.Add();
  *engine_error = *good;
  const ObservationViews views = ViewObservations(observations);
  ASSERT_EQ(views.usable.size(), 2u);
  ASSERT_EQ(views.invalid.size(), 4u);
  EXPECT_EQ(views.invalid[1]->message(), "ground_truth: must be finite");
  EXPECT_EQ(views.invalid[2]->message(), "frame.encoding: must be RAW_RGB8, PNG or JPEG");

  RewardValues reward;
  reward.dual = 0.5f;
  const std::vector<StatusOr<RewardValues>> results = {
      reward, InvalidArgumentError("frame: 3 bytes, expected 12 (2x2x3)")};
  v1::ComputeRewardsResponse response;
  EXPECT_EQ(ItemsToProto(views, results, response.mutable_items()), 1u);
  ASSERT_EQ(response.items_size(), 4);
  EXPECT_FLOAT_EQ(response.items(0).reward().dual(), 0.5f);
  EXPECT_EQ(response.items(1).error().message(), "observations[1].ground_truth: must be finite");
  EXPECT_EQ(response.items(2).error().message(),
            "observations[2].frame.encoding: must be RAW_RGB8, PNG or JPEG");
  EXPECT_EQ(response.items(3).error().message(),
            "observations[3].frame: 3 bytes, expected 12 (2x2x3)");
  EXPECT_EQ(response.items(3).error().code(), static_cast<int32_t>(StatusCode::kInvalidArgument));
}

TEST(ConvertTest, CountersFillEnvStepsFromFramesAndTheQueriesWhenRead) {
  SessionCounters c;
  c.frames = 10;
  c.frame_errors = 2;
  c.queries_sampled = 3;
  c.labels_stored = 4;
  c.env_reward_sum = 1.5;
  const v1::Counters without = CountersToProto(c, std::nullopt);
  EXPECT_EQ(without.frames(), 10u);
  EXPECT_EQ(without.env_steps(), 10u);
  EXPECT_EQ(without.labels(), 4u);
  EXPECT_EQ(without.queries_pending(), 0u);
  storage::QueryStatusCounts queries;
  queries.pending = 5;
  queries.failed = 1;
  const v1::Counters with = CountersToProto(c, queries);
  EXPECT_EQ(with.queries_pending(), 5u);
  EXPECT_EQ(with.queries_failed(), 1u);
}

TEST(ConvertTest, AddCountersSumsEveryField) {
  // Every field set to a distinct value, so that a field left out shows.
  v1::Counters one;
  const google::protobuf::Descriptor* descriptor = v1::Counters::descriptor();
  const google::protobuf::Reflection* reflection = v1::Counters::GetReflection();
  for (int i = 0; i < descriptor->field_count(); ++i) {
    const google::protobuf::FieldDescriptor* field = descriptor->field(i);
    if (field->cpp_type() == google::protobuf::FieldDescriptor::CPPTYPE_DOUBLE) {
      reflection->SetDouble(&one, field, i + 0.5);
    } else {
      reflection->SetUInt64(&one, field, static_cast<uint64_t>(i + 1));
    }
  }
  v1::Counters sum;
  AddCounters(one, &sum);
  AddCounters(one, &sum);
  for (int i = 0; i < descriptor->field_count(); ++i) {
    const google::protobuf::FieldDescriptor* field = descriptor->field(i);
    if (field->cpp_type() == google::protobuf::FieldDescriptor::CPPTYPE_DOUBLE) {
      EXPECT_DOUBLE_EQ(reflection->GetDouble(sum, field), 2 * (i + 0.5)) << field->name();
    } else {
      EXPECT_EQ(reflection->GetUInt64(sum, field), 2u * (i + 1)) << field->name();
    }
  }
}

TEST(ConvertTest, OutcomesAndQueryStatuses) {
  using Kind = storage::LabelOutcome::Kind;
  EXPECT_EQ(OutcomeToProto(Kind::kAccepted), v1::IngestLabelsResponse::Item::ACCEPTED);
  EXPECT_EQ(OutcomeToProto(Kind::kDuplicate), v1::IngestLabelsResponse::Item::DUPLICATE);
  EXPECT_EQ(OutcomeToProto(Kind::kRejected), v1::IngestLabelsResponse::Item::REJECTED);
  EXPECT_EQ(QueryStatusToProto(storage::QueryStatus::kPending), v1::Query::PENDING);
  EXPECT_EQ(QueryStatusToProto(storage::QueryStatus::kFailed), v1::Query::FAILED);
}

TEST(ConvertTest, RequestChecks) {
  EXPECT_EQ(RequireSessionId("").message(), "session_id: must not be empty");
  EXPECT_TRUE(RequireSessionId("s").ok());
  EXPECT_TRUE(CheckLabelerId(std::string(256, 'x')).ok());
  EXPECT_EQ(CheckLabelerId(std::string(257, 'x')).message(), "labeler_id: 257 bytes; at most 256");
}

}  // namespace
}  // namespace ar3l::reward::server

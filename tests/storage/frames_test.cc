#include <gtest/gtest.h>

#include <cmath>

#include "storage/database.h"
#include "tests/storage/test_support.h"

namespace ar3l::storage {
namespace {

using testing::ExpectSameFrame;
using testing::MakePngFrame;
using testing::MakeRawFrame;
using testing::StorageTest;

class StorageFramesTest : public StorageTest {
 protected:
  void SetUp() override {
    StorageTest::SetUp();
    CreateSession("s1");
  }
};

TEST_F(StorageFramesTest, RawFrameRoundTrips) {
  const Frame frame = MakeRawFrame(5, 8, 6);
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t id, db_->frames().Insert("s1", frame, 777));
  AR3L_ASSERT_OK_AND_ASSIGN(StoredFrame stored, db_->frames().Get(id));
  EXPECT_EQ(stored.id, id);
  EXPECT_EQ(stored.session_id, "s1");
  EXPECT_EQ(stored.size_bytes, 8 * 6 * 3);
  EXPECT_EQ(stored.created_unix_ms, 777);
  ExpectSameFrame(frame, stored.frame);
}

TEST_F(StorageFramesTest, EncodedFrameWithNulBytesAndNoGroundTruthRoundTrips) {
  Frame frame = MakePngFrame(3);
  frame.ground_truth.reset();
  ASSERT_NE(frame.data.find('\0'), std::string::npos);
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t id, db_->frames().Insert("s1", frame, 1));
  AR3L_ASSERT_OK_AND_ASSIGN(StoredFrame stored, db_->frames().Get(id));
  ExpectSameFrame(frame, stored.frame);
  EXPECT_FALSE(stored.frame.ground_truth.has_value());

  frame.encoding = ImageEncoding::kJpeg;
  frame.ground_truth = -0.25;
  AR3L_ASSERT_OK_AND_ASSIGN(id, db_->frames().Insert("s1", frame, 1));
  AR3L_ASSERT_OK_AND_ASSIGN(stored, db_->frames().Get(id));
  ExpectSameFrame(frame, stored.frame);
}

TEST_F(StorageFramesTest, CountIsPerSession) {
  CreateSession("s2");
  for (int i = 0; i < 3; ++i) AR3L_ASSERT_OK(db_->frames().Insert("s1", MakeRawFrame(i), 1));
  AR3L_ASSERT_OK(db_->frames().Insert("s2", MakeRawFrame(9), 1));
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t s1, db_->frames().CountForSession("s1"));
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t s2, db_->frames().CountForSession("s2"));
  EXPECT_EQ(s1, 3);
  EXPECT_EQ(s2, 1);
  AR3L_EXPECT_CODE(db_->frames().CountForSession("nope"), StatusCode::kNotFound);
}

TEST_F(StorageFramesTest, UnknownSessionForeignKeyIsAClearNotFound) {
  StatusOr<int64_t> id = db_->frames().Insert("ghost", MakeRawFrame(1), 1);
  AR3L_EXPECT_CODE(id, StatusCode::kNotFound);
  EXPECT_NE(id.status().message().find("session 'ghost' not found"), std::string::npos)
      << id.status().ToString();
}

TEST_F(StorageFramesTest, GetUnknownIsNotFound) {
  AR3L_EXPECT_CODE(db_->frames().Get(12345), StatusCode::kNotFound);
  AR3L_EXPECT_CODE(db_->frames().Get(-1), StatusCode::kNotFound);
}

TEST_F(StorageFramesTest, MalformedFramesAreInvalidArgument) {
  Frame empty = MakePngFrame(1);
  empty.data.clear();
  AR3L_EXPECT_CODE(db_->frames().Insert("s1", empty, 1), StatusCode::kInvalidArgument);

  Frame short_raw = MakeRawFrame(1, 4, 3);
  short_raw.data.pop_back();
  AR3L_EXPECT_CODE(db_->frames().Insert("s1", short_raw, 1), StatusCode::kInvalidArgument);

  Frame sizeless_raw = MakeRawFrame(1);
  sizeless_raw.width = 0;
  AR3L_EXPECT_CODE(db_->frames().Insert("s1", sizeless_raw, 1), StatusCode::kInvalidArgument);

  Frame negative_step = MakeRawFrame(1);
  negative_step.step = -1;
  AR3L_EXPECT_CODE(db_->frames().Insert("s1", negative_step, 1), StatusCode::kInvalidArgument);

  Frame nan_truth = MakeRawFrame(1);
  nan_truth.ground_truth = std::nan("");
  AR3L_EXPECT_CODE(db_->frames().Insert("s1", nan_truth, 1), StatusCode::kInvalidArgument);

  Frame bad_encoding = MakePngFrame(1);
  bad_encoding.encoding = static_cast<ImageEncoding>(42);
  AR3L_EXPECT_CODE(db_->frames().Insert("s1", bad_encoding, 1), StatusCode::kInvalidArgument);

  Frame huge_side = MakePngFrame(1);
  huge_side.width = 1 << 20;
  AR3L_EXPECT_CODE(db_->frames().Insert("s1", huge_side, 1), StatusCode::kInvalidArgument);

  AR3L_ASSERT_OK_AND_ASSIGN(int64_t count, db_->frames().CountForSession("s1"));
  EXPECT_EQ(count, 0);
}

TEST_F(StorageFramesTest, ListForSessionGivesSummariesInIdOrder) {
  CreateSession("s2");
  Frame first = MakeRawFrame(1);
  first.env_id = "env-a";
  first.episode_id = "ep-1";
  first.step = 4;
  first.ground_truth = 0.5;
  Frame second = MakePngFrame(2);
  second.ground_truth.reset();
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t id1, db_->frames().Insert("s1", first, 1));
  AR3L_ASSERT_OK(db_->frames().Insert("s2", MakeRawFrame(3), 1));
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t id2, db_->frames().Insert("s1", second, 1));
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<FrameSummary> frames, db_->frames().ListForSession("s1"));
  ASSERT_EQ(frames.size(), 2u);
  EXPECT_EQ(frames[0].id, id1);
  EXPECT_EQ(frames[0].env_id, "env-a");
  EXPECT_EQ(frames[0].episode_id, "ep-1");
  EXPECT_EQ(frames[0].step, 4);
  EXPECT_EQ(frames[0].ground_truth, std::optional<double>(0.5));
  EXPECT_EQ(frames[1].id, id2);
  EXPECT_FALSE(frames[1].ground_truth.has_value());
  AR3L_EXPECT_CODE(db_->frames().ListForSession("nope"), StatusCode::kNotFound);
  CreateSession("empty");
  AR3L_ASSERT_OK_AND_ASSIGN(frames, db_->frames().ListForSession("empty"));
  EXPECT_TRUE(frames.empty());
}

}  // namespace
}  // namespace ar3l::storage

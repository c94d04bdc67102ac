#include <gtest/gtest.h>

#include <string>
#include <vector>

#include "storage/database.h"
#include "tests/storage/test_support.h"

namespace ar3l::storage {
namespace {

using testing::StorageTest;

std::string Blob(int version, size_t size = 1000) {
  std::string blob(size, '\0');
  for (size_t i = 0; i < size; ++i) blob[i] = static_cast<char>((version * 13 + i) & 0xff);
  return blob;
}

class StorageCheckpointsTest : public StorageTest {
 protected:
  void SetUp() override {
    StorageTest::SetUp();
    CreateSession("s1");
  }
  void SaveVersions(std::initializer_list<int> versions) {
    for (int version : versions) {
      AR3L_ASSERT_OK(db_->checkpoints().Save("s1", version, Blob(version),
                                             "{\"loss\":" + std::to_string(version) + "}",
                                             100 + version));
    }
  }
};

TEST_F(StorageCheckpointsTest, SaveThenLoadRoundTrips) {
  SaveVersions({3});
  AR3L_ASSERT_OK_AND_ASSIGN(Checkpoint checkpoint, db_->checkpoints().Load("s1", 3));
  EXPECT_EQ(checkpoint.session_id, "s1");
  EXPECT_EQ(checkpoint.version, 3);
  EXPECT_EQ(checkpoint.blob, Blob(3));
  EXPECT_EQ(checkpoint.metrics, "{\"loss\":3}");
  EXPECT_EQ(checkpoint.created_unix_ms, 103);
}

TEST_F(StorageCheckpointsTest, LoadLatestPicksTheHighestVersion) {
  SaveVersions({2, 10, 5});
  AR3L_ASSERT_OK_AND_ASSIGN(Checkpoint latest, db_->checkpoints().LoadLatest("s1"));
  EXPECT_EQ(latest.version, 10);
  EXPECT_EQ(latest.blob, Blob(10));
}

TEST_F(StorageCheckpointsTest, SameVersionTwiceIsAlreadyExists) {
  SaveVersions({1});
  AR3L_EXPECT_CODE(db_->checkpoints().Save("s1", 1, "other", "{}", 1), StatusCode::kAlreadyExists);
  AR3L_ASSERT_OK_AND_ASSIGN(Checkpoint kept, db_->checkpoints().Load("s1", 1));
  EXPECT_EQ(kept.blob, Blob(1));
}

TEST_F(StorageCheckpointsTest, MissingCheckpointsAreNotFound) {
  AR3L_EXPECT_CODE(db_->checkpoints().LoadLatest("s1"), StatusCode::kNotFound);
  AR3L_EXPECT_CODE(db_->checkpoints().Load("s1", 1), StatusCode::kNotFound);
  AR3L_EXPECT_CODE(db_->checkpoints().Save("ghost", 1, "w", "{}", 1), StatusCode::kNotFound);
  AR3L_EXPECT_CODE(db_->checkpoints().ListVersions("ghost"), StatusCode::kNotFound);
  AR3L_EXPECT_CODE(db_->checkpoints().Prune("ghost", 1), StatusCode::kNotFound);
}

TEST_F(StorageCheckpointsTest, ListVersionsIsAscendingWithoutBlobs) {
  SaveVersions({4, 1, 9});
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<CheckpointInfo> versions,
                            db_->checkpoints().ListVersions("s1"));
  ASSERT_EQ(versions.size(), 3u);
  EXPECT_EQ(versions[0].version, 1);
  EXPECT_EQ(versions[1].version, 4);
  EXPECT_EQ(versions[2].version, 9);
  EXPECT_EQ(versions[2].size_bytes, 1000);
  EXPECT_EQ(versions[2].metrics, "{\"loss\":9}");
}

TEST_F(StorageCheckpointsTest, PruneKeepsTheNewest) {
  SaveVersions({1, 2, 3, 4, 5});
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t removed, db_->checkpoints().Prune("s1", 2));
  EXPECT_EQ(removed, 3);
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<CheckpointInfo> versions,
                            db_->checkpoints().ListVersions("s1"));
  ASSERT_EQ(versions.size(), 2u);
  EXPECT_EQ(versions[0].version, 4);
  EXPECT_EQ(versions[1].version, 5);
  AR3L_ASSERT_OK_AND_ASSIGN(removed, db_->checkpoints().Prune("s1", 10));
  EXPECT_EQ(removed, 0);
  AR3L_ASSERT_OK_AND_ASSIGN(removed, db_->checkpoints().Prune("s1", 0));
  EXPECT_EQ(removed, 2);
  AR3L_EXPECT_CODE(db_->checkpoints().Prune("s1", -1), StatusCode::kInvalidArgument);
}

TEST_F(StorageCheckpointsTest, PruneOnlyTouchesItsSession) {
  CreateSession("s2");
  SaveVersions({1, 2});
  AR3L_ASSERT_OK(db_->checkpoints().Save("s2", 1, "w", "{}", 1));
  AR3L_ASSERT_OK(db_->checkpoints().Prune("s1", 0));
  AR3L_EXPECT_OK(db_->checkpoints().Load("s2", 1));
}

TEST_F(StorageCheckpointsTest, LargeBlobRoundTrips) {
  const std::string big = Blob(7, 8u << 20);
  AR3L_ASSERT_OK(db_->checkpoints().Save("s1", 7, big, "{}", 1));
  AR3L_ASSERT_OK_AND_ASSIGN(Checkpoint loaded, db_->checkpoints().LoadLatest("s1"));
  EXPECT_EQ(loaded.blob.size(), big.size());
  EXPECT_TRUE(loaded.blob == big);
}

TEST_F(StorageCheckpointsTest, InvalidCheckpointsAreInvalidArgument) {
  AR3L_EXPECT_CODE(db_->checkpoints().Save("s1", -1, "w", "{}", 1), StatusCode::kInvalidArgument);
  AR3L_EXPECT_CODE(db_->checkpoints().Save("s1", 1, "", "{}", 1), StatusCode::kInvalidArgument);
  AR3L_EXPECT_CODE(db_->checkpoints().Save("", 1, "w", "{}", 1), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace ar3l::storage

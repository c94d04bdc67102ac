#include <gtest/gtest.h>

#include "storage/database.h"
#include "tests/storage/test_support.h"

namespace ar3l::storage {
namespace {

using testing::MakeLabelRecord;
using testing::MakeRawFrame;
using testing::MakeSession;
using testing::StorageTest;

class StorageSessionsTest : public StorageTest {};

TEST_F(StorageSessionsTest, CreateThenGetRoundTrips) {
  Session session = MakeSession("s1");
  session.model_version = 42;  // ignored: a new session starts at 0
  AR3L_ASSERT_OK_AND_ASSIGN(Session created, db_->sessions().Create(session, 1234));
  EXPECT_EQ(created.model_version, 0);
  EXPECT_EQ(created.created_unix_ms, 1234);

  AR3L_ASSERT_OK_AND_ASSIGN(Session loaded, db_->sessions().Get("s1"));
  EXPECT_EQ(loaded.id, "s1");
  EXPECT_EQ(loaded.goal, session.goal);
  EXPECT_EQ(loaded.config, session.config);
  EXPECT_EQ(loaded.model_version, 0);
  EXPECT_EQ(loaded.created_unix_ms, 1234);
}

TEST_F(StorageSessionsTest, DuplicateIdIsAlreadyExists) {
  AR3L_ASSERT_OK(db_->sessions().Create(MakeSession("s1"), 1));
  Session again = MakeSession("s1");
  again.goal = "something else";
  StatusOr<Session> duplicate = db_->sessions().Create(again, 2);
  AR3L_EXPECT_CODE(duplicate, StatusCode::kAlreadyExists);
  EXPECT_NE(duplicate.status().message().find("'s1'"), std::string::npos);
  AR3L_ASSERT_OK_AND_ASSIGN(Session kept, db_->sessions().Get("s1"));
  EXPECT_EQ(kept.goal, MakeSession("s1").goal);
}

TEST_F(StorageSessionsTest, GetUnknownIsNotFound) {
  AR3L_EXPECT_CODE(db_->sessions().Get("nope"), StatusCode::kNotFound);
}

TEST_F(StorageSessionsTest, ListReturnsAllOldestFirst) {
  AR3L_ASSERT_OK(db_->sessions().Create(MakeSession("b"), 20));
  AR3L_ASSERT_OK(db_->sessions().Create(MakeSession("a"), 30));
  AR3L_ASSERT_OK(db_->sessions().Create(MakeSession("c"), 10));
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<Session> sessions, db_->sessions().List());
  ASSERT_EQ(sessions.size(), 3u);
  EXPECT_EQ(sessions[0].id, "c");
  EXPECT_EQ(sessions[1].id, "b");
  EXPECT_EQ(sessions[2].id, "a");
}

TEST_F(StorageSessionsTest, ListOfEmptyDatabaseIsEmpty) {
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<Session> sessions, db_->sessions().List());
  EXPECT_TRUE(sessions.empty());
}

TEST_F(StorageSessionsTest, SetModelVersionUpdatesAndChecksItsInput) {
  CreateSession("s1");
  AR3L_ASSERT_OK(db_->sessions().SetModelVersion("s1", 7));
  AR3L_ASSERT_OK_AND_ASSIGN(Session loaded, db_->sessions().Get("s1"));
  EXPECT_EQ(loaded.model_version, 7);
  AR3L_EXPECT_CODE(db_->sessions().SetModelVersion("nope", 1), StatusCode::kNotFound);
  AR3L_EXPECT_CODE(db_->sessions().SetModelVersion("s1", -1), StatusCode::kInvalidArgument);
}

TEST_F(StorageSessionsTest, DeleteRemovesTheSessionAndEverythingItOwns) {
  CreateSession("doomed");
  CreateSession("kept");
  for (const std::string id : {"doomed", "kept"}) {
    AR3L_ASSERT_OK(db_->frames().Insert(id, MakeRawFrame(1), 1));
    const int64_t labelled = CreateQuery(id, 2);
    CreateQuery(id, 3);  // stays pending
    AR3L_ASSERT_OK(db_->labels().InsertForQuery(labelled, MakeLabelRecord(1), 2));
    AR3L_ASSERT_OK(
        db_->labels().InsertInline(id, MakeRawFrame(4), MakeRawFrame(5), MakeLabelRecord(0), 3));
    AR3L_ASSERT_OK(db_->checkpoints().Save(id, 1, "weights", "{}", 4));
  }
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LabelledPair> doomed_labels,
                            db_->labels().ListForSession("doomed", 0, 100));
  ASSERT_EQ(doomed_labels.size(), 2u);

  AR3L_ASSERT_OK(db_->sessions().Delete("doomed"));

  AR3L_EXPECT_CODE(db_->sessions().Get("doomed"), StatusCode::kNotFound);
  AR3L_EXPECT_CODE(db_->frames().CountForSession("doomed"), StatusCode::kNotFound);
  AR3L_EXPECT_CODE(db_->labels().Get(doomed_labels[0].label.id), StatusCode::kNotFound);
  AR3L_EXPECT_CODE(db_->frames().Get(doomed_labels[0].first.id), StatusCode::kNotFound);
  AR3L_EXPECT_CODE(db_->checkpoints().LoadLatest("doomed"), StatusCode::kNotFound);
  AR3L_ASSERT_OK_AND_ASSIGN(QueryStatusCounts all, db_->queries().CountAllByStatus());
  EXPECT_EQ(all.pending + all.leased + all.labelled + all.failed, 2);  // only "kept"'s

  // The other session is untouched.
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t kept_frames, db_->frames().CountForSession("kept"));
  EXPECT_EQ(kept_frames, 7);
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t kept_labels, db_->labels().CountForSession("kept"));
  EXPECT_EQ(kept_labels, 2);
  AR3L_EXPECT_OK(db_->checkpoints().LoadLatest("kept"));
  AR3L_EXPECT_OK(db_->CheckIntegrity());

  // The id can be reused afterwards.
  AR3L_EXPECT_OK(db_->sessions().Create(MakeSession("doomed"), 5));
}

TEST_F(StorageSessionsTest, DeleteUnknownIsNotFound) {
  AR3L_EXPECT_CODE(db_->sessions().Delete("nope"), StatusCode::kNotFound);
}

}  // namespace
}  // namespace ar3l::storage

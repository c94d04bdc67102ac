// Garbage files, empty strings and oversized values give clear errors, never crashes.
#include <gtest/gtest.h>

#include <fstream>
#include <random>
#include <string>

#include "storage/database.h"
#include "tests/storage/test_support.h"

namespace ar3l::storage {
namespace {

using testing::MakeLabelRecord;
using testing::MakePngFrame;
using testing::MakeRawFrame;
using testing::MakeSession;
using testing::StorageTest;
using testing::TempDir;

void WriteFile(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

std::string RandomBytes(size_t size, unsigned seed) {
  std::mt19937 generator(seed);
  std::string bytes(size, '\0');
  for (char& c : bytes) c = static_cast<char>(generator() & 0xff);
  return bytes;
}

TEST(StorageOpenTest, GarbageFilesAreRefusedWithAnError) {
  TempDir dir;
  const std::string small = dir.File("small.db");
  WriteFile(small, "this is not a database, just some text\n");
  const std::string large = dir.File("large.db");
  WriteFile(large, RandomBytes(64 * 1024, 1));
  for (const std::string& path : {small, large}) {
    StatusOr<std::unique_ptr<Database>> db = Database::Open(path);
    ASSERT_FALSE(db.ok()) << path;
    EXPECT_EQ(db.status().code(), StatusCode::kFailedPrecondition) << db.status().ToString();
    EXPECT_NE(db.status().message().find(path), std::string::npos) << db.status().ToString();
  }
}

TEST(StorageOpenTest, UnusablePathsAreErrors) {
  TempDir dir;
  AR3L_EXPECT_CODE(Database::Open(""), StatusCode::kInvalidArgument);
  EXPECT_FALSE(Database::Open(dir.File("missing/dir/x.db")).ok());
  EXPECT_FALSE(Database::Open(dir.path().string()).ok());  // a directory
}

TEST(StorageOpenTest, BadOptionsAreInvalidArgument) {
  TempDir dir;
  DatabaseOptions negative_timeout;
  negative_timeout.busy_timeout = std::chrono::milliseconds(-1);
  AR3L_EXPECT_CODE(Database::Open(dir.File("a.db"), negative_timeout),
                   StatusCode::kInvalidArgument);
  DatabaseOptions no_attempts;
  no_attempts.max_query_attempts = 0;
  AR3L_EXPECT_CODE(Database::Open(dir.File("a.db"), no_attempts), StatusCode::kInvalidArgument);
  DatabaseOptions bad_sync;
  bad_sync.synchronous = static_cast<Synchronous>(99);
  AR3L_EXPECT_CODE(Database::Open(dir.File("a.db"), bad_sync), StatusCode::kInvalidArgument);
}

TEST(StorageOpenTest, CorruptedDatabaseIsReportedNotCrashedOn) {
  TempDir dir;
  const std::string path = dir.File("corrupt.db");
  int64_t page_size = 0;
  {
    AR3L_ASSERT_OK_AND_ASSIGN(std::unique_ptr<Database> db, Database::Open(path));
    AR3L_ASSERT_OK(db->sessions().Create(MakeSession("s1"), 1));
    for (int i = 0; i < 100; ++i) {
      AR3L_ASSERT_OK(db->frames().Insert("s1", MakeRawFrame(i, 16, 16), i));
    }
    AR3L_ASSERT_OK_AND_ASSIGN(DatabaseInfo info, db->Describe());
    page_size = info.page_size;
    ASSERT_GT(info.page_count, 12);
  }  // closing the last connection checkpoints the WAL into the file
  {
    std::fstream file(path, std::ios::binary | std::ios::in | std::ios::out);
    const std::string garbage = RandomBytes(static_cast<size_t>(page_size) * 8, 2);
    file.seekp(page_size * 2);  // skip the header page, trash the next eight
    file.write(garbage.data(), static_cast<std::streamsize>(garbage.size()));
  }
  StatusOr<std::unique_ptr<Database>> db = Database::Open(path);
  if (!db.ok()) {
    SUCCEED() << "refused at open: " << db.status().ToString();
    return;
  }
  EXPECT_FALSE((*db)->CheckIntegrity().ok());
  // Reads over the damaged pages fail or succeed, but do not crash.
  for (int64_t id = 1; id <= 100; ++id) (void)(*db)->frames().Get(id);
  (void)(*db)->sessions().List();
}

class StorageBadInputTest : public StorageTest {
 protected:
  DatabaseOptions Options() const override {
    DatabaseOptions options;
    options.limits.max_id_bytes = 64;
    options.limits.max_text_bytes = 1024;
    options.limits.max_frame_bytes = 4096;
    options.limits.max_checkpoint_bytes = 8192;
    return options;
  }
  void SetUp() override {
    StorageTest::SetUp();
    CreateSession("s1");
  }
};

TEST_F(StorageBadInputTest, EmptyStringsAreRefusedWhereAValueIsRequired) {
  Session no_id = MakeSession("");
  AR3L_EXPECT_CODE(db_->sessions().Create(no_id, 1), StatusCode::kInvalidArgument);
  Session no_goal = MakeSession("s2");
  no_goal.goal.clear();
  AR3L_EXPECT_CODE(db_->sessions().Create(no_goal, 1), StatusCode::kInvalidArgument);
  AR3L_EXPECT_CODE(db_->sessions().Get(""), StatusCode::kNotFound);
  AR3L_EXPECT_CODE(db_->frames().Insert("", MakeRawFrame(1), 1), StatusCode::kInvalidArgument);
  AR3L_EXPECT_CODE(db_->queries().CreateWithFrames("", MakeRawFrame(1), MakeRawFrame(2), 1),
                   StatusCode::kInvalidArgument);
  AR3L_ASSERT_OK_AND_ASSIGN(
      LabelOutcome outcome,
      db_->labels().InsertInline("", MakeRawFrame(1), MakeRawFrame(2), MakeLabelRecord(1), 1));
  EXPECT_EQ(outcome.kind, LabelOutcome::Kind::kRejected);
  AR3L_EXPECT_CODE(db_->checkpoints().Save("", 1, "w", "", 1), StatusCode::kInvalidArgument);
  AR3L_EXPECT_CODE(db_->vlm_cache().Put("", VlmCacheEntry(), 1), StatusCode::kInvalidArgument);
}

TEST_F(StorageBadInputTest, EmptyOptionalStringsAreStoredAsEmpty) {
  Session bare = MakeSession("bare");
  bare.config.clear();
  AR3L_ASSERT_OK(db_->sessions().Create(bare, 1));
  AR3L_ASSERT_OK_AND_ASSIGN(Session loaded, db_->sessions().Get("bare"));
  EXPECT_EQ(loaded.config, "");
  LabelRecord record;  // label 0, every string empty
  AR3L_ASSERT_OK_AND_ASSIGN(
      LabelOutcome outcome,
      db_->labels().InsertInline("bare", MakePngFrame(1), MakePngFrame(2), record, 1));
  ASSERT_EQ(outcome.kind, LabelOutcome::Kind::kAccepted) << outcome.reason;
  AR3L_ASSERT_OK_AND_ASSIGN(StoredLabel label, db_->labels().Get(outcome.label_id));
  EXPECT_EQ(label.record.raw_answer, "");
}

TEST_F(StorageBadInputTest, OversizedValuesAreInvalidArgument) {
  const std::string long_id(65, 'x');
  const std::string long_text(1025, 't');
  AR3L_EXPECT_CODE(db_->sessions().Create(MakeSession(long_id), 1), StatusCode::kInvalidArgument);
  Session long_goal = MakeSession("s2");
  long_goal.goal = long_text;
  AR3L_EXPECT_CODE(db_->sessions().Create(long_goal, 1), StatusCode::kInvalidArgument);
  Session long_config = MakeSession("s3");
  long_config.config = long_text;
  AR3L_EXPECT_CODE(db_->sessions().Create(long_config, 1), StatusCode::kInvalidArgument);

  const Frame big_frame = MakeRawFrame(1, 64, 64);  // 12 KiB > 4 KiB
  AR3L_EXPECT_CODE(db_->frames().Insert("s1", big_frame, 1), StatusCode::kInvalidArgument);
  Frame long_env = MakeRawFrame(1);
  long_env.env_id = long_id;
  AR3L_EXPECT_CODE(db_->frames().Insert("s1", long_env, 1), StatusCode::kInvalidArgument);

  LabelRecord long_answer = MakeLabelRecord(1);
  long_answer.raw_answer = long_text;
  AR3L_ASSERT_OK_AND_ASSIGN(
      int64_t query_id, db_->queries().CreateWithFrames("s1", MakeRawFrame(1), MakeRawFrame(2), 1));
  AR3L_ASSERT_OK_AND_ASSIGN(LabelOutcome outcome,
                            db_->labels().InsertForQuery(query_id, long_answer, 1));
  EXPECT_EQ(outcome.kind, LabelOutcome::Kind::kRejected);
  EXPECT_NE(outcome.reason.find("raw_answer"), std::string::npos) << outcome.reason;

  AR3L_EXPECT_CODE(db_->checkpoints().Save("s1", 1, std::string(8193, 'w'), "{}", 1),
                   StatusCode::kInvalidArgument);
  AR3L_EXPECT_CODE(db_->checkpoints().Save("s1", 1, "w", long_text, 1),
                   StatusCode::kInvalidArgument);
  VlmCacheEntry long_entry;
  long_entry.answer = long_text;
  AR3L_EXPECT_CODE(db_->vlm_cache().Put("k", long_entry, 1), StatusCode::kInvalidArgument);
  AR3L_EXPECT_CODE(db_->queries().Fail(query_id, long_text, 1), StatusCode::kInvalidArgument);
  LeaseRequest long_labeler;
  long_labeler.max_queries = 1;
  long_labeler.lease_ms = 1;
  long_labeler.labeler_id = long_id;
  AR3L_EXPECT_CODE(db_->queries().Lease(long_labeler, 1), StatusCode::kInvalidArgument);
}

TEST_F(StorageBadInputTest, NegativeNumbersAreRefused) {
  Frame negative = MakeRawFrame(1);
  negative.width = -4;
  AR3L_EXPECT_CODE(db_->frames().Insert("s1", negative, 1), StatusCode::kInvalidArgument);
  LabelRecord record = MakeLabelRecord(1);
  record.latency_ms = -5;
  AR3L_ASSERT_OK_AND_ASSIGN(
      LabelOutcome outcome,
      db_->labels().InsertInline("s1", MakeRawFrame(1), MakeRawFrame(2), record, 1));
  EXPECT_EQ(outcome.kind, LabelOutcome::Kind::kRejected);
  AR3L_EXPECT_CODE(db_->labels().ListForSession("s1", -100, 10), StatusCode::kOk);
}

TEST_F(StorageBadInputTest, StringsWithNulBytesRoundTrip) {
  Session session = MakeSession(std::string("nul\0id", 6));
  session.goal = std::string("go\0al", 5);
  AR3L_ASSERT_OK(db_->sessions().Create(session, 1));
  AR3L_ASSERT_OK_AND_ASSIGN(Session loaded, db_->sessions().Get(session.id));
  EXPECT_EQ(loaded.id, session.id);
  EXPECT_EQ(loaded.goal, session.goal);
  AR3L_EXPECT_CODE(db_->sessions().Get("nul"), StatusCode::kNotFound);
}

}  // namespace
}  // namespace ar3l::storage

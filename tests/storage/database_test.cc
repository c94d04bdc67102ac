// Whole-database operations: online backup, integrity check, the statement cache and
// concurrent use of every repository from several threads.
#include "storage/database.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <thread>
#include <vector>

#include "storage/internal/sqlite.h"
#include "tests/storage/test_support.h"

namespace ar3l::storage {
namespace {

using testing::MakeLabelRecord;
using testing::MakeRawFrame;
using testing::StorageTest;

class StorageDatabaseTest : public StorageTest {
 protected:
  void SetUp() override {
    StorageTest::SetUp();
    CreateSession("s1");
  }
};

TEST_F(StorageDatabaseTest, BackupCopiesEverything) {
  for (int i = 0; i < 50; ++i) {
    AR3L_ASSERT_OK(db_->labels().InsertInline("s1", MakeRawFrame(i, 32, 32),
                                              MakeRawFrame(i + 1, 32, 32), MakeLabelRecord(1), i));
  }
  AR3L_ASSERT_OK(db_->checkpoints().Save("s1", 1, std::string(100000, 'w'), "{}", 1));
  const std::string backup_path = temp_dir_.File("backup.db");
  AR3L_ASSERT_OK(db_->BackupTo(backup_path));

  AR3L_ASSERT_OK_AND_ASSIGN(std::unique_ptr<Database> backup, Database::Open(backup_path));
  AR3L_EXPECT_OK(backup->CheckIntegrity());
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t labels, backup->labels().CountForSession("s1"));
  EXPECT_EQ(labels, 50);
  AR3L_ASSERT_OK_AND_ASSIGN(Checkpoint checkpoint, backup->checkpoints().LoadLatest("s1"));
  EXPECT_EQ(checkpoint.blob.size(), 100000u);
  AR3L_ASSERT_OK_AND_ASSIGN(DatabaseInfo info, backup->Describe());
  EXPECT_EQ(info.journal_mode, "wal");
}

TEST_F(StorageDatabaseTest, BackupWhileAnotherThreadWritesIsConsistent) {
  for (int i = 0; i < 200; ++i) {
    AR3L_ASSERT_OK(db_->frames().Insert("s1", MakeRawFrame(i, 64, 64), i));
  }
  std::atomic<bool> stop{false};
  std::atomic<int> written{0};
  std::thread writer([&] {
    for (int i = 0; i < 2000 && !stop; ++i) {
      StatusOr<LabelOutcome> outcome = db_->labels().InsertInline(
          "s1", MakeRawFrame(i, 16, 16), MakeRawFrame(i + 1, 16, 16), MakeLabelRecord(0), i);
      EXPECT_TRUE(outcome.ok()) << outcome.status().ToString();
      ++written;
    }
  });
  const std::string backup_path = temp_dir_.File("backup.db");
  Status backed_up = db_->BackupTo(backup_path);
  stop = true;
  writer.join();
  AR3L_ASSERT_OK(backed_up);
  AR3L_ASSERT_OK_AND_ASSIGN(std::unique_ptr<Database> backup, Database::Open(backup_path));
  AR3L_EXPECT_OK(backup->CheckIntegrity());
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t frames, backup->frames().CountForSession("s1"));
  EXPECT_GE(frames, 200);
}

TEST_F(StorageDatabaseTest, InMemoryDatabaseCanBeBackedUpToAFile) {
  AR3L_ASSERT_OK_AND_ASSIGN(std::unique_ptr<Database> memory, Database::Open(":memory:"));
  AR3L_ASSERT_OK(memory->sessions().Create(testing::MakeSession("m"), 1));
  const std::string backup_path = temp_dir_.File("from-memory.db");
  AR3L_ASSERT_OK(memory->BackupTo(backup_path));
  AR3L_ASSERT_OK_AND_ASSIGN(std::unique_ptr<Database> backup, Database::Open(backup_path));
  AR3L_EXPECT_OK(backup->sessions().Get("m"));
}

TEST_F(StorageDatabaseTest, BackupToAnUnwritablePathIsAnError) {
  AR3L_EXPECT_CODE(db_->BackupTo(""), StatusCode::kInvalidArgument);
  EXPECT_FALSE(db_->BackupTo(temp_dir_.File("no/such/dir/backup.db")).ok());
  EXPECT_FALSE(db_->BackupTo(temp_dir_.path().string()).ok());  // a directory
}

// Two servers on one file both served the same sessions (issue: exclusive lock on start).
TEST_F(StorageDatabaseTest, ALockedDatabaseRefusesASecondOwnerNamingTheFirst) {
  const std::string path = temp_dir_.File("owned.db");
  DatabaseOptions owned;
  owned.lock_owner = "first-owner";
  AR3L_ASSERT_OK_AND_ASSIGN(std::unique_ptr<Database> first, Database::Open(path, owned));

  owned.lock_owner = "second-owner";
  StatusOr<std::unique_ptr<Database>> second = Database::Open(path, owned);
  ASSERT_FALSE(second.ok());
  EXPECT_EQ(second.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(second.status().message().find("is in use by first-owner pid " +
                                           std::to_string(getpid()) + " on "),
            std::string::npos)
      << second.status().ToString();
  EXPECT_NE(second.status().message().find(path + ".lock"), std::string::npos);

  // Readers that take no lock (sqlite3, backups, batch --from-db) still open it.
  AR3L_ASSERT_OK_AND_ASSIGN(std::unique_ptr<Database> reader, Database::Open(path));
  reader.reset();
  first.reset();  // releases the lock
  AR3L_EXPECT_OK(Database::Open(path, owned).status());
}

TEST_F(StorageDatabaseTest, IntegrityCheckOfAHealthyDatabaseIsOk) {
  CreateQuery("s1", 1);
  AR3L_EXPECT_OK(db_->CheckIntegrity());
}

TEST_F(StorageDatabaseTest, NestedUseOfTheSameStatementGetsAPrivateCopy) {
  AR3L_ASSERT_OK_AND_ASSIGN(internal::SqliteHandle handle, internal::OpenSqlite(db_path_));
  internal::Connection conn(std::move(handle));
  const std::string sql = "SELECT id FROM sessions WHERE id = ?1";
  AR3L_ASSERT_OK_AND_ASSIGN(internal::Statement outer, conn.Prepare(sql));
  outer.BindText(1, "s1");
  AR3L_ASSERT_OK_AND_ASSIGN(bool outer_row, outer.Step());
  ASSERT_TRUE(outer_row);
  {
    AR3L_ASSERT_OK_AND_ASSIGN(internal::Statement inner, conn.Prepare(sql));
    inner.BindText(1, "nope");
    AR3L_ASSERT_OK_AND_ASSIGN(bool inner_row, inner.Step());
    EXPECT_FALSE(inner_row);
  }
  EXPECT_EQ(outer.ColumnText(0), "s1");  // the outer statement was not disturbed
}

TEST_F(StorageDatabaseTest, TransactionRollsBackUnlessCommitted) {
  AR3L_ASSERT_OK_AND_ASSIGN(internal::SqliteHandle handle, internal::OpenSqlite(db_path_));
  internal::Connection conn(std::move(handle));
  const std::string insert =
      "INSERT INTO sessions (id, goal, config, created_unix_ms) VALUES (?1, 'g', '', 0)";
  {
    internal::Transaction transaction(conn);
    AR3L_ASSERT_OK(transaction.Begin());
    AR3L_ASSERT_OK_AND_ASSIGN(internal::Statement stmt, conn.Prepare(insert));
    stmt.BindText(1, "rolled-back");
    AR3L_ASSERT_OK(stmt.Run());
  }  // no Commit
  EXPECT_FALSE(conn.in_transaction());
  {
    internal::Transaction transaction(conn);
    AR3L_ASSERT_OK(transaction.Begin());
    AR3L_ASSERT_OK_AND_ASSIGN(internal::Statement stmt, conn.Prepare(insert));
    stmt.BindText(1, "committed");
    AR3L_ASSERT_OK(stmt.Run());
    AR3L_ASSERT_OK(transaction.Commit());
  }
  AR3L_EXPECT_CODE(db_->sessions().Get("rolled-back"), StatusCode::kNotFound);
  AR3L_EXPECT_OK(db_->sessions().Get("committed"));
}

TEST_F(StorageDatabaseTest, EveryRepositoryIsSafeToUseFromSeveralThreads) {
  constexpr int kThreads = 4;
  constexpr int kRounds = 40;
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([this, t] {
      const std::string session = "t" + std::to_string(t);
      EXPECT_TRUE(db_->sessions().Create(testing::MakeSession(session), t).ok());
      for (int i = 0; i < kRounds; ++i) {
        StatusOr<int64_t> query =
            db_->queries().CreateWithFrames(session, MakeRawFrame(i), MakeRawFrame(i + 1), i);
        ASSERT_TRUE(query.ok()) << query.status().ToString();
        LeaseRequest request;
        request.session_id = session;
        request.max_queries = 1;
        request.lease_ms = 1000;
        StatusOr<std::vector<LeasedQuery>> leased = db_->queries().Lease(request, i);
        ASSERT_TRUE(leased.ok()) << leased.status().ToString();
        ASSERT_EQ(leased->size(), 1u);
        StatusOr<LabelOutcome> outcome =
            db_->labels().InsertForQuery(leased->front().query.id, MakeLabelRecord(1), i);
        ASSERT_TRUE(outcome.ok()) << outcome.status().ToString();
        EXPECT_EQ(outcome->kind, LabelOutcome::Kind::kAccepted);
        EXPECT_TRUE(db_->vlm_cache().Put("k" + std::to_string(i), VlmCacheEntry(), i).ok());
        EXPECT_TRUE(db_->vlm_cache().Get("k" + std::to_string(i)).ok());
        EXPECT_TRUE(db_->labels().ListForSession(session, 0, 5).ok());
      }
      EXPECT_TRUE(db_->checkpoints().Save(session, 1, "w", "{}", 1).ok());
    });
  }
  for (std::thread& thread : threads) thread.join();
  for (int t = 0; t < kThreads; ++t) {
    AR3L_ASSERT_OK_AND_ASSIGN(int64_t labels,
                              db_->labels().CountForSession("t" + std::to_string(t)));
    EXPECT_EQ(labels, kRounds);
  }
  AR3L_EXPECT_OK(db_->CheckIntegrity());
}

}  // namespace
}  // namespace ar3l::storage

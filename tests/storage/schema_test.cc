// Schema creation, migrations and the connection settings every Database runs with.
#include "storage/internal/schema.h"

#include <gtest/gtest.h>

#include <string>
#include <vector>

#include "storage/database.h"
#include "storage/internal/sqlite.h"
#include "tests/storage/test_support.h"

namespace ar3l::storage {
namespace {

using internal::Connection;
using testing::MakeSession;
using testing::StorageTest;
using testing::TempDir;

// A bare SQLite connection, to inspect or tamper with a file behind the Database's back.
std::unique_ptr<Connection> OpenRaw(const std::string& path) {
  StatusOr<internal::SqliteHandle> handle = internal::OpenSqlite(path);
  EXPECT_TRUE(handle.ok()) << handle.status().ToString();
  if (!handle.ok()) return nullptr;
  return std::make_unique<Connection>(std::move(handle).value());
}

int64_t RawUserVersion(const std::string& path) {
  std::unique_ptr<Connection> raw = OpenRaw(path);
  if (raw == nullptr) return -1;
  StatusOr<int64_t> version = raw->QueryInt64("PRAGMA user_version");
  return version.ok() ? *version : -1;
}

bool TableExists(Connection& conn, const std::string& name) {
  StatusOr<internal::Statement> stmt =
      conn.Prepare("SELECT 1 FROM sqlite_schema WHERE type = 'table' AND name = ?1");
  if (!stmt.ok()) return false;
  stmt->BindText(1, name);
  StatusOr<bool> found = stmt->Step();
  return found.ok() && *found;
}

class StorageSchemaTest : public StorageTest {};

TEST_F(StorageSchemaTest, FreshDatabaseHasLatestUserVersion) {
  AR3L_ASSERT_OK_AND_ASSIGN(DatabaseInfo info, db_->Describe());
  EXPECT_EQ(info.schema_version, Database::LatestSchemaVersion());
  EXPECT_GE(Database::LatestSchemaVersion(), 1);
  db_.reset();
  EXPECT_EQ(RawUserVersion(db_path_), Database::LatestSchemaVersion());
}

TEST_F(StorageSchemaTest, ConnectionRunsWithWalForeignKeysAndFullSync) {
  AR3L_ASSERT_OK_AND_ASSIGN(DatabaseInfo info, db_->Describe());
  EXPECT_EQ(info.journal_mode, "wal");
  EXPECT_TRUE(info.foreign_keys);
  EXPECT_EQ(info.synchronous, 2);  // FULL
  EXPECT_EQ(info.busy_timeout_ms, 5000);
}

TEST_F(StorageSchemaTest, OptionsAreApplied) {
  DatabaseOptions options;
  options.synchronous = Synchronous::kNormal;
  options.busy_timeout = std::chrono::milliseconds(250);
  std::unique_ptr<Database> other = OpenAgain(options);
  ASSERT_NE(other, nullptr);
  AR3L_ASSERT_OK_AND_ASSIGN(DatabaseInfo info, other->Describe());
  EXPECT_EQ(info.synchronous, 1);  // NORMAL
  EXPECT_EQ(info.busy_timeout_ms, 250);
}

TEST_F(StorageSchemaTest, WalJournalIsPersistentInTheFile) {
  db_.reset();
  std::unique_ptr<Connection> raw = OpenRaw(db_path_);
  ASSERT_NE(raw, nullptr);
  AR3L_ASSERT_OK_AND_ASSIGN(std::string mode, raw->QueryText("PRAGMA journal_mode"));
  EXPECT_EQ(mode, "wal");
}

TEST_F(StorageSchemaTest, ReopeningIsANoOp) {
  AR3L_ASSERT_OK(db_->sessions().Create(MakeSession("kept"), 1000));
  db_.reset();
  std::unique_ptr<Connection> raw = OpenRaw(db_path_);
  ASSERT_NE(raw, nullptr);
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t objects_before,
                            raw->QueryInt64("SELECT count(*) FROM sqlite_schema"));
  raw.reset();

  db_ = OpenAgain();
  ASSERT_NE(db_, nullptr);
  AR3L_EXPECT_OK(db_->sessions().Get("kept"));
  db_.reset();

  EXPECT_EQ(RawUserVersion(db_path_), Database::LatestSchemaVersion());
  raw = OpenRaw(db_path_);
  ASSERT_NE(raw, nullptr);
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t objects_after,
                            raw->QueryInt64("SELECT count(*) FROM sqlite_schema"));
  EXPECT_EQ(objects_after, objects_before);
}

TEST_F(StorageSchemaTest, NewerSchemaVersionIsFailedPrecondition) {
  db_.reset();
  {
    std::unique_ptr<Connection> raw = OpenRaw(db_path_);
    ASSERT_NE(raw, nullptr);
    AR3L_ASSERT_OK(raw->ExecuteScript("PRAGMA user_version = " +
                                      std::to_string(Database::LatestSchemaVersion() + 1)));
  }
  StatusOr<std::unique_ptr<Database>> reopened = Database::Open(db_path_);
  ASSERT_FALSE(reopened.ok());
  EXPECT_EQ(reopened.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(reopened.status().message().find("newer"), std::string::npos)
      << reopened.status().ToString();
  // The file is left untouched.
  EXPECT_EQ(RawUserVersion(db_path_), Database::LatestSchemaVersion() + 1);
}

TEST_F(StorageSchemaTest, MigrationsAreNumberedConsecutivelyFromOne) {
  const std::vector<internal::Migration> migrations = internal::Migrations();
  ASSERT_FALSE(migrations.empty());
  for (size_t i = 0; i < migrations.size(); ++i) {
    EXPECT_EQ(migrations[i].version, static_cast<int>(i) + 1);
  }
  EXPECT_EQ(migrations.back().version, Database::LatestSchemaVersion());
}

TEST(StorageMigrationTest, StepsAreAppliedInOrderAndOnlyOnce) {
  TempDir dir;
  std::unique_ptr<Connection> conn = OpenRaw(dir.File("m.db"));
  ASSERT_NE(conn, nullptr);
  const std::vector<internal::Migration> steps = {
      {1, "a", "CREATE TABLE a (x INTEGER);"},
      {2, "b", "CREATE TABLE b (x INTEGER); INSERT INTO a VALUES (1);"},
      {3, "c", "ALTER TABLE a ADD COLUMN y TEXT;"},
  };
  AR3L_ASSERT_OK(internal::Migrate(*conn, steps));
  AR3L_ASSERT_OK(internal::Migrate(*conn, steps));  // second run: nothing to do
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t version, conn->QueryInt64("PRAGMA user_version"));
  EXPECT_EQ(version, 3);
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t rows, conn->QueryInt64("SELECT count(*) FROM a"));
  EXPECT_EQ(rows, 1);  // step 2 ran exactly once
  EXPECT_TRUE(TableExists(*conn, "b"));
}

TEST(StorageMigrationTest, FailingStepRollsBackAndKeepsTheVersion) {
  TempDir dir;
  std::unique_ptr<Connection> conn = OpenRaw(dir.File("m.db"));
  ASSERT_NE(conn, nullptr);
  std::vector<internal::Migration> steps = {
      {1, "a", "CREATE TABLE a (x INTEGER);"},
      {2, "broken", "CREATE TABLE b (x INTEGER); INSERT INTO no_such_table VALUES (1);"},
  };
  Status status = internal::Migrate(*conn, steps);
  EXPECT_FALSE(status.ok());
  EXPECT_NE(status.message().find("migration 2"), std::string::npos) << status.ToString();
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t version, conn->QueryInt64("PRAGMA user_version"));
  EXPECT_EQ(version, 1);
  EXPECT_TRUE(TableExists(*conn, "a"));
  EXPECT_FALSE(TableExists(*conn, "b"));  // rolled back with the failed step

  steps[1].sql = "CREATE TABLE b (x INTEGER);";
  AR3L_ASSERT_OK(internal::Migrate(*conn, steps));
  AR3L_ASSERT_OK_AND_ASSIGN(version, conn->QueryInt64("PRAGMA user_version"));
  EXPECT_EQ(version, 2);
  EXPECT_TRUE(TableExists(*conn, "b"));
}

TEST(StorageMigrationTest, AnotherApplicationsDatabaseIsRefused) {
  TempDir dir;
  const std::string path = dir.File("other.db");
  {
    std::unique_ptr<Connection> raw = OpenRaw(path);
    ASSERT_NE(raw, nullptr);
    AR3L_ASSERT_OK(raw->ExecuteScript("CREATE TABLE customers (name TEXT);"));
  }
  StatusOr<std::unique_ptr<Database>> db = Database::Open(path);
  ASSERT_FALSE(db.ok());
  EXPECT_EQ(db.status().code(), StatusCode::kFailedPrecondition) << db.status().ToString();
  EXPECT_NE(db.status().message().find("not an AR3L database"), std::string::npos);
}

TEST(StorageMigrationTest, InMemoryDatabaseIsMigratedAndUsable) {
  AR3L_ASSERT_OK_AND_ASSIGN(std::unique_ptr<Database> db, Database::Open(":memory:"));
  AR3L_ASSERT_OK_AND_ASSIGN(DatabaseInfo info, db->Describe());
  EXPECT_EQ(info.journal_mode, "memory");
  EXPECT_EQ(info.schema_version, Database::LatestSchemaVersion());
  AR3L_ASSERT_OK(db->sessions().Create(MakeSession("mem"), 1));
  AR3L_EXPECT_OK(db->sessions().Get("mem"));
}

}  // namespace
}  // namespace ar3l::storage

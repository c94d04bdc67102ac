// Query lifecycle: creation, leasing (oldest first, with frames), expiry, failure and the
// attempt cap, and concurrent leasers.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <set>
#include <thread>
#include <vector>

#include "storage/database.h"
#include "storage/internal/schema.h"
#include "storage/internal/sqlite.h"
#include "tests/storage/test_support.h"

namespace ar3l::storage {
namespace {

using testing::ExpectSameFrame;
using testing::MakeLabelRecord;
using testing::MakeRawFrame;
using testing::StorageTest;

constexpr int kMaxAttempts = 3;

LeaseRequest Request(int max_queries, int64_t lease_ms, std::optional<std::string> session = {}) {
  LeaseRequest request;
  request.session_id = std::move(session);
  request.max_queries = max_queries;
  request.lease_ms = lease_ms;
  request.labeler_id = "labeler-1";
  return request;
}

std::vector<int64_t> Ids(const std::vector<LeasedQuery>& leased) {
  std::vector<int64_t> ids;
  for (const LeasedQuery& query : leased) ids.push_back(query.query.id);
  return ids;
}

class StorageQueriesTest : public StorageTest {
 protected:
  DatabaseOptions Options() const override {
    DatabaseOptions options;
    options.max_query_attempts = kMaxAttempts;
    return options;
  }
  void SetUp() override {
    StorageTest::SetUp();
    CreateSession("s1");
  }
};

TEST_F(StorageQueriesTest, CreateWithFramesStoresBothFramesAndAPendingQuery) {
  const Frame first = MakeRawFrame(10);
  const Frame second = MakeRawFrame(11);
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t id, db_->queries().CreateWithFrames("s1", first, second, 500));
  AR3L_ASSERT_OK_AND_ASSIGN(Query query, db_->queries().Get(id));
  EXPECT_EQ(query.session_id, "s1");
  EXPECT_EQ(query.status, QueryStatus::kPending);
  EXPECT_EQ(query.attempts, 0);
  EXPECT_FALSE(query.lease_deadline_unix_ms.has_value());
  EXPECT_EQ(query.created_unix_ms, 500);
  AR3L_ASSERT_OK_AND_ASSIGN(StoredFrame stored_first, db_->frames().Get(query.first_frame_id));
  AR3L_ASSERT_OK_AND_ASSIGN(StoredFrame stored_second, db_->frames().Get(query.second_frame_id));
  ExpectSameFrame(first, stored_first.frame);
  ExpectSameFrame(second, stored_second.frame);
}

TEST_F(StorageQueriesTest, CreateWithFramesChecksItsInput) {
  AR3L_EXPECT_CODE(db_->queries().CreateWithFrames("ghost", MakeRawFrame(1), MakeRawFrame(2), 1),
                   StatusCode::kNotFound);
  Frame bad = MakeRawFrame(2);
  bad.data.clear();
  AR3L_EXPECT_CODE(db_->queries().CreateWithFrames("s1", MakeRawFrame(1), bad, 1),
                   StatusCode::kInvalidArgument);
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t frames, db_->frames().CountForSession("s1"));
  EXPECT_EQ(frames, 0);  // nothing half-written
}

TEST_F(StorageQueriesTest, GetUnknownIsNotFound) {
  AR3L_EXPECT_CODE(db_->queries().Get(999), StatusCode::kNotFound);
}

TEST_F(StorageQueriesTest, LeaseReturnsOldestPendingWithGoalAndFrames) {
  const int64_t q1 = CreateQuery("s1", 1, 100);
  const int64_t q2 = CreateQuery("s1", 2, 200);
  const int64_t q3 = CreateQuery("s1", 3, 300);

  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LeasedQuery> leased,
                            db_->queries().Lease(Request(2, 1000), 5000));
  ASSERT_EQ(leased.size(), 2u);
  EXPECT_EQ(Ids(leased), (std::vector<int64_t>{q1, q2}));
  const LeasedQuery& first = leased[0];
  EXPECT_EQ(first.goal, testing::MakeSession("s1").goal);
  EXPECT_EQ(first.query.status, QueryStatus::kLeased);
  EXPECT_EQ(first.query.lease_deadline_unix_ms, 6000);
  EXPECT_EQ(first.query.labeler_id, "labeler-1");
  EXPECT_EQ(first.first.id, first.query.first_frame_id);
  ExpectSameFrame(MakeRawFrame(2), first.first.frame);  // CreateQuery(seed 1) -> frames 2, 3
  ExpectSameFrame(MakeRawFrame(3), first.second.frame);
  EXPECT_EQ(first.first.frame.ground_truth, 1.0);
  EXPECT_EQ(first.second.frame.ground_truth, 1.5);

  AR3L_ASSERT_OK_AND_ASSIGN(leased, db_->queries().Lease(Request(10, 1000), 5001));
  EXPECT_EQ(Ids(leased), (std::vector<int64_t>{q3}));
  AR3L_ASSERT_OK_AND_ASSIGN(leased, db_->queries().Lease(Request(10, 1000), 5002));
  EXPECT_TRUE(leased.empty());
}

TEST_F(StorageQueriesTest, LeaseCanBeLimitedToOneSession) {
  CreateSession("s2");
  CreateQuery("s1", 1);
  const int64_t other = CreateQuery("s2", 2);
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LeasedQuery> leased,
                            db_->queries().Lease(Request(10, 1000, "s2"), 5000));
  EXPECT_EQ(Ids(leased), (std::vector<int64_t>{other}));
  AR3L_EXPECT_CODE(db_->queries().Lease(Request(10, 1000, "ghost"), 5000), StatusCode::kNotFound);
}

TEST_F(StorageQueriesTest, LeaseValidatesItsArguments) {
  AR3L_EXPECT_CODE(db_->queries().Lease(Request(0, 1000), 1), StatusCode::kInvalidArgument);
  AR3L_EXPECT_CODE(db_->queries().Lease(Request(QueryRepository::kMaxLeaseBatch + 1, 1000), 1),
                   StatusCode::kInvalidArgument);
  AR3L_EXPECT_CODE(db_->queries().Lease(Request(1, 0), 1), StatusCode::kInvalidArgument);
  AR3L_EXPECT_CODE(db_->queries().Lease(Request(1, QueryRepository::kMaxLeaseMs + 1), 1),
                   StatusCode::kInvalidArgument);
  AR3L_EXPECT_CODE(db_->queries().Lease(Request(1, 1000, ""), 1), StatusCode::kInvalidArgument);
}

TEST_F(StorageQueriesTest, ExpiredLeaseReturnsToPendingWithOneMoreAttempt) {
  const int64_t id = CreateQuery("s1", 1);
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LeasedQuery> leased,
                            db_->queries().Lease(Request(1, 500), 1000));
  ASSERT_EQ(leased.size(), 1u);

  // Still leased just before the deadline: nobody else gets it.
  AR3L_ASSERT_OK_AND_ASSIGN(leased, db_->queries().Lease(Request(1, 500), 1499));
  EXPECT_TRUE(leased.empty());

  AR3L_ASSERT_OK_AND_ASSIGN(int64_t expired, db_->queries().ReclaimExpiredLeases(1500));
  EXPECT_EQ(expired, 1);
  AR3L_ASSERT_OK_AND_ASSIGN(Query query, db_->queries().Get(id));
  EXPECT_EQ(query.status, QueryStatus::kPending);
  EXPECT_EQ(query.attempts, 1);
  EXPECT_EQ(query.last_error, "lease expired");
  EXPECT_FALSE(query.lease_deadline_unix_ms.has_value());

  AR3L_ASSERT_OK_AND_ASSIGN(leased, db_->queries().Lease(Request(1, 500), 1500));
  EXPECT_EQ(Ids(leased), (std::vector<int64_t>{id}));
  EXPECT_EQ(leased[0].query.attempts, 1);
}

TEST_F(StorageQueriesTest, LeaseItselfReclaimsExpiredLeases) {
  const int64_t id = CreateQuery("s1", 1);
  AR3L_ASSERT_OK(db_->queries().Lease(Request(1, 100), 1000));
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LeasedQuery> leased,
                            db_->queries().Lease(Request(1, 100), 2000));
  EXPECT_EQ(Ids(leased), (std::vector<int64_t>{id}));
  EXPECT_EQ(leased[0].query.attempts, 1);
}

TEST_F(StorageQueriesTest, AttemptCapMarksAnExpiringQueryFailed) {
  const int64_t id = CreateQuery("s1", 1);
  int64_t now = 1000;
  for (int attempt = 0; attempt < kMaxAttempts; ++attempt) {
    AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LeasedQuery> leased,
                              db_->queries().Lease(Request(1, 100), now));
    ASSERT_EQ(leased.size(), 1u) << "attempt " << attempt;
    now += 100;  // let the lease expire
  }
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LeasedQuery> leased,
                            db_->queries().Lease(Request(1, 100), now));
  EXPECT_TRUE(leased.empty());
  AR3L_ASSERT_OK_AND_ASSIGN(Query query, db_->queries().Get(id));
  EXPECT_EQ(query.status, QueryStatus::kFailed);
  EXPECT_EQ(query.attempts, kMaxAttempts);
  AR3L_ASSERT_OK_AND_ASSIGN(QueryStatusCounts counts, db_->queries().CountByStatus("s1"));
  EXPECT_EQ(counts.failed, 1);
  EXPECT_EQ(counts.pending + counts.leased + counts.labelled, 0);
}

TEST_F(StorageQueriesTest, LoweredCapFailsPendingQueriesOnTheNextLease) {
  const int64_t id = CreateQuery("s1", 1);
  AR3L_ASSERT_OK(db_->queries().Fail(id, "timeout", 10));
  AR3L_ASSERT_OK(db_->queries().Fail(id, "timeout", 20));  // attempts 2 < 3: pending
  DatabaseOptions strict;
  strict.max_query_attempts = 2;
  std::unique_ptr<Database> other = OpenAgain(strict);
  ASSERT_NE(other, nullptr);
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LeasedQuery> leased,
                            other->queries().Lease(Request(1, 100), 30));
  EXPECT_TRUE(leased.empty());
  AR3L_ASSERT_OK_AND_ASSIGN(Query query, db_->queries().Get(id));
  EXPECT_EQ(query.status, QueryStatus::kFailed);
}

TEST_F(StorageQueriesTest, FailReturnsToPendingThenFailsAtTheCap) {
  const int64_t id = CreateQuery("s1", 1);
  AR3L_ASSERT_OK(db_->queries().Lease(Request(1, 10000), 100));
  AR3L_ASSERT_OK_AND_ASSIGN(Query query, db_->queries().Fail(id, "HTTP 503", 200));
  EXPECT_EQ(query.status, QueryStatus::kPending);
  EXPECT_EQ(query.attempts, 1);
  EXPECT_EQ(query.last_error, "HTTP 503");
  EXPECT_EQ(query.updated_unix_ms, 200);
  EXPECT_FALSE(query.lease_deadline_unix_ms.has_value());

  AR3L_ASSERT_OK_AND_ASSIGN(query, db_->queries().Fail(id, "HTTP 503", 300));
  EXPECT_EQ(query.status, QueryStatus::kPending);
  AR3L_ASSERT_OK_AND_ASSIGN(query, db_->queries().Fail(id, "unparseable answer", 400));
  EXPECT_EQ(query.status, QueryStatus::kFailed);
  EXPECT_EQ(query.attempts, kMaxAttempts);
  EXPECT_EQ(query.last_error, "unparseable answer");

  AR3L_EXPECT_CODE(db_->queries().Fail(id, "again", 500), StatusCode::kFailedPrecondition);
}

TEST_F(StorageQueriesTest, FailOfUnknownOrLabelledQueryIsRefused) {
  AR3L_EXPECT_CODE(db_->queries().Fail(999, "x", 1), StatusCode::kNotFound);
  const int64_t id = CreateQuery("s1", 1);
  AR3L_ASSERT_OK(db_->labels().InsertForQuery(id, MakeLabelRecord(1), 2));
  AR3L_EXPECT_CODE(db_->queries().Fail(id, "x", 3), StatusCode::kFailedPrecondition);
}

TEST_F(StorageQueriesTest, CountByStatusCoversEveryState) {
  CreateSession("s2");
  const int64_t labelled = CreateQuery("s1", 1);
  const int64_t failed = CreateQuery("s1", 2);
  CreateQuery("s1", 3);
  CreateQuery("s1", 4);
  CreateQuery("s2", 5);
  AR3L_ASSERT_OK(db_->labels().InsertForQuery(labelled, MakeLabelRecord(0), 1));
  for (int i = 0; i < kMaxAttempts; ++i) AR3L_ASSERT_OK(db_->queries().Fail(failed, "x", 1));
  AR3L_ASSERT_OK(db_->queries().Lease(Request(1, 1000, "s1"), 1));

  AR3L_ASSERT_OK_AND_ASSIGN(QueryStatusCounts s1, db_->queries().CountByStatus("s1"));
  EXPECT_EQ(s1.pending, 1);
  EXPECT_EQ(s1.leased, 1);
  EXPECT_EQ(s1.labelled, 1);
  EXPECT_EQ(s1.failed, 1);
  AR3L_ASSERT_OK_AND_ASSIGN(QueryStatusCounts all, db_->queries().CountAllByStatus());
  EXPECT_EQ(all.pending, 2);
  AR3L_EXPECT_CODE(db_->queries().CountByStatus("ghost"), StatusCode::kNotFound);
}

// Each leaser loops until nothing is pending; returns what it got.
std::vector<int64_t> LeaseUntilEmpty(Database& db, const std::string& labeler) {
  std::vector<int64_t> ids;
  LeaseRequest request = Request(3, 60000);
  request.labeler_id = labeler;
  while (true) {
    StatusOr<std::vector<LeasedQuery>> leased = db.queries().Lease(request, 1000);
    EXPECT_TRUE(leased.ok()) << leased.status().ToString();
    if (!leased.ok() || leased->empty()) return ids;
    for (const LeasedQuery& query : *leased) ids.push_back(query.query.id);
  }
}

void ExpectDisjointAndComplete(const std::vector<int64_t>& a, const std::vector<int64_t>& b,
                               const std::set<int64_t>& all) {
  std::set<int64_t> seen;
  for (int64_t id : a) EXPECT_TRUE(seen.insert(id).second) << "query " << id << " twice";
  for (int64_t id : b) EXPECT_TRUE(seen.insert(id).second) << "query " << id << " twice";
  EXPECT_EQ(seen, all);
}

TEST_F(StorageQueriesTest, ConcurrentLeasersOnOneDatabaseNeverShareAQuery) {
  std::set<int64_t> all;
  for (int i = 0; i < 150; ++i) all.insert(CreateQuery("s1", i));
  std::vector<int64_t> a, b;
  std::thread first([&] { a = LeaseUntilEmpty(*db_, "a"); });
  std::thread second([&] { b = LeaseUntilEmpty(*db_, "b"); });
  first.join();
  second.join();
  ExpectDisjointAndComplete(a, b, all);
}

TEST_F(StorageQueriesTest, ConcurrentLeasersOnSeparateConnectionsNeverShareAQuery) {
  std::set<int64_t> all;
  for (int i = 0; i < 150; ++i) all.insert(CreateQuery("s1", i));
  std::unique_ptr<Database> other = OpenAgain();
  ASSERT_NE(other, nullptr);
  std::vector<int64_t> a, b;
  std::thread first([&] { a = LeaseUntilEmpty(*db_, "a"); });
  std::thread second([&] { b = LeaseUntilEmpty(*other, "b"); });
  first.join();
  second.join();
  ExpectDisjointAndComplete(a, b, all);
}

}  // namespace
}  // namespace ar3l::storage

namespace ar3l::storage {
namespace {

TEST_F(StorageQueriesTest, CreateWithFramesRecordsHowThePairWasChosen) {
  AR3L_ASSERT_OK_AND_ASSIGN(
      int64_t active, db_->queries().CreateWithFrames("s1", MakeRawFrame(1), MakeRawFrame(2), 5,
                                                      {"disagreement", 0.125}));
  AR3L_ASSERT_OK_AND_ASSIGN(Query query, db_->queries().Get(active));
  EXPECT_EQ(query.selection.strategy, "disagreement");
  EXPECT_EQ(query.selection.score, 0.125);
  AR3L_ASSERT_OK_AND_ASSIGN(
      int64_t plain, db_->queries().CreateWithFrames("s1", MakeRawFrame(3), MakeRawFrame(4), 5));
  AR3L_ASSERT_OK_AND_ASSIGN(query, db_->queries().Get(plain));
  EXPECT_EQ(query.selection.strategy, "uniform");
  EXPECT_FALSE(query.selection.score.has_value());
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LeasedQuery> leased,
                            db_->queries().Lease(Request(10, 1000), 6));
  ASSERT_EQ(leased.size(), 2u);
  EXPECT_EQ(leased[0].query.selection.strategy, "disagreement");  // the lease carries it too

  auto bad = db_->queries().CreateWithFrames("s1", MakeRawFrame(5), MakeRawFrame(6), 5,
                                             {"greedy", std::nullopt});
  AR3L_EXPECT_CODE(bad, StatusCode::kInvalidArgument);
  EXPECT_NE(bad.status().message().find("selection.strategy"), std::string::npos);
  AR3L_EXPECT_CODE(db_->queries().CreateWithFrames("s1", MakeRawFrame(5), MakeRawFrame(6), 5,
                                                   {"entropy", std::nan("")}),
                   StatusCode::kInvalidArgument);
}

// A query written before schema version 3 reads as chosen by nobody in particular.
TEST(StorageQuerySelectionMigrationTest, VersionTwoQueriesReadWithNoStrategy) {
  testing::TempDir dir;
  const std::string path = dir.File("v2.db");
  {
    StatusOr<internal::SqliteHandle> handle = internal::OpenSqlite(path);
    ASSERT_TRUE(handle.ok()) << handle.status().ToString();
    internal::Connection conn(std::move(handle).value());
    const std::vector<internal::Migration> all = internal::Migrations();
    AR3L_ASSERT_OK(internal::Migrate(conn, {all[0], all[1]}));
    AR3L_ASSERT_OK(conn.ExecuteScript(
        "INSERT INTO sessions (id, goal, config, created_unix_ms) VALUES ('s1', 'g', '', 1);"
        "INSERT INTO frames (session_id, env_id, episode_id, step, encoding, width, height, data, "
        "size_bytes, created_unix_ms) VALUES ('s1', 'e', 'p', 0, 'png', 1, 1, x'01', 1, 1), "
        "('s1', 'e', 'p', 1, 'png', 1, 1, x'02', 1, 1);"
        "INSERT INTO queries (session_id, first_frame_id, second_frame_id, created_unix_ms, "
        "updated_unix_ms) VALUES ('s1', 1, 2, 1, 1);"));
  }
  AR3L_ASSERT_OK_AND_ASSIGN(std::unique_ptr<Database> db, Database::Open(path));
  AR3L_ASSERT_OK_AND_ASSIGN(Query query, db->queries().Get(1));
  EXPECT_EQ(query.selection.strategy, "");
  EXPECT_FALSE(query.selection.score.has_value());
}

}  // namespace
}  // namespace ar3l::storage

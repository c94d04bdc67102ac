#include <gtest/gtest.h>

#include <optional>
#include <string>
#include <vector>

#include "storage/database.h"
#include "storage/internal/schema.h"
#include "storage/internal/sqlite.h"
#include "tests/storage/test_support.h"

namespace ar3l::storage {
namespace {

using testing::StorageTest;

BatchLabelRow Row(const std::string& job, const std::string& key, BatchItemStatus status,
                  int64_t ordinal = 0) {
  BatchLabelRow row;
  row.job = job;
  row.item_key = key;
  row.ordinal = ordinal;
  row.task = "CartPole-v1";
  row.first_ref = "/data/CartPole-v1/1/230.png";
  row.second_ref = "/data/CartPole-v1/1/231.png";
  row.truth = 1;
  row.status = status;
  if (status == BatchItemStatus::kLabelled) row.label = 1;
  if (status != BatchItemStatus::kLabelled) row.error = "unparseable answer";
  row.raw_answers = R"(["2"])";
  row.backend = "gemini";
  row.model = "gemini-2.0-flash";
  row.prompt_style = "S1";
  row.settings = "fp-1";
  row.latency_ms = 812;
  row.input_tokens = 540;
  row.output_tokens = 1;
  row.attempts = 2;
  row.cached = false;
  return row;
}

class StorageBatchLabelsTest : public StorageTest {};

TEST_F(StorageBatchLabelsTest, PutThenGetRoundTripsEveryField) {
  BatchLabelRow row = Row("job", "CartPole-v1/1/23", BatchItemStatus::kLabelled, 7);
  row.cached = true;
  AR3L_ASSERT_OK(db_->batch_labels().Put(row, 1234));
  AR3L_ASSERT_OK_AND_ASSIGN(std::optional<BatchLabelRow> got,
                            db_->batch_labels().Get("job", "CartPole-v1/1/23"));
  ASSERT_TRUE(got.has_value());
  EXPECT_EQ(got->job, "job");
  EXPECT_EQ(got->item_key, "CartPole-v1/1/23");
  EXPECT_EQ(got->ordinal, 7);
  EXPECT_EQ(got->task, row.task);
  EXPECT_EQ(got->first_ref, row.first_ref);
  EXPECT_EQ(got->second_ref, row.second_ref);
  EXPECT_EQ(got->truth, std::optional<int>(1));
  EXPECT_EQ(got->status, BatchItemStatus::kLabelled);
  EXPECT_EQ(got->label, std::optional<int>(1));
  EXPECT_EQ(got->error, "");
  EXPECT_EQ(got->raw_answers, row.raw_answers);
  EXPECT_EQ(got->backend, "gemini");
  EXPECT_EQ(got->model, "gemini-2.0-flash");
  EXPECT_EQ(got->prompt_style, "S1");
  EXPECT_EQ(got->settings, "fp-1");
  EXPECT_EQ(got->latency_ms, 812);
  EXPECT_EQ(got->input_tokens, 540);
  EXPECT_EQ(got->output_tokens, 1);
  EXPECT_EQ(got->attempts, 2);
  EXPECT_TRUE(got->cached);
  EXPECT_EQ(got->created_unix_ms, 1234);
}

TEST_F(StorageBatchLabelsTest, MissingItemIsNullopt) {
  AR3L_ASSERT_OK_AND_ASSIGN(std::optional<BatchLabelRow> got, db_->batch_labels().Get("j", "k"));
  EXPECT_FALSE(got.has_value());
}

TEST_F(StorageBatchLabelsTest, NullTruthAndLabelRoundTrip) {
  BatchLabelRow row = Row("job", "k", BatchItemStatus::kInvalid);
  row.truth.reset();
  AR3L_ASSERT_OK(db_->batch_labels().Put(row, 1));
  AR3L_ASSERT_OK_AND_ASSIGN(std::optional<BatchLabelRow> got, db_->batch_labels().Get("job", "k"));
  ASSERT_TRUE(got.has_value());
  EXPECT_FALSE(got->truth.has_value());
  EXPECT_FALSE(got->label.has_value());
  EXPECT_EQ(got->status, BatchItemStatus::kInvalid);
  EXPECT_EQ(got->error, "unparseable answer");
}

TEST_F(StorageBatchLabelsTest, PutReplacesARetriedItem) {
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("job", "k", BatchItemStatus::kFailed), 1));
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("job", "k", BatchItemStatus::kLabelled), 2));
  AR3L_ASSERT_OK_AND_ASSIGN(std::optional<BatchLabelRow> got, db_->batch_labels().Get("job", "k"));
  ASSERT_TRUE(got.has_value());
  EXPECT_EQ(got->status, BatchItemStatus::kLabelled);
  EXPECT_EQ(got->created_unix_ms, 2);
  AR3L_ASSERT_OK_AND_ASSIGN(BatchStatusCounts counts, db_->batch_labels().Count("job"));
  EXPECT_EQ(counts.total(), 1);
}

TEST_F(StorageBatchLabelsTest, ListIsPerJobInOrdinalOrder) {
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("a", "x/10", BatchItemStatus::kLabelled, 2), 1));
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("a", "x/9", BatchItemStatus::kInvalid, 1), 1));
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("a", "x/2", BatchItemStatus::kFailed, 0), 1));
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("b", "x/1", BatchItemStatus::kLabelled, 0), 1));
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<BatchLabelRow> rows, db_->batch_labels().List("a"));
  ASSERT_EQ(rows.size(), 3u);
  EXPECT_EQ(rows[0].item_key, "x/2");
  EXPECT_EQ(rows[1].item_key, "x/9");
  EXPECT_EQ(rows[2].item_key, "x/10");
  AR3L_ASSERT_OK_AND_ASSIGN(rows, db_->batch_labels().List("none"));
  EXPECT_TRUE(rows.empty());
}

TEST_F(StorageBatchLabelsTest, StatesAndCounts) {
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("a", "1", BatchItemStatus::kLabelled), 1));
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("a", "2", BatchItemStatus::kLabelled), 1));
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("a", "3", BatchItemStatus::kInvalid), 1));
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("a", "4", BatchItemStatus::kFailed), 1));
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("b", "1", BatchItemStatus::kFailed), 1));
  BatchLabelRow other_settings = Row("a", "5", BatchItemStatus::kLabelled);
  other_settings.settings = "fp-2";
  AR3L_ASSERT_OK(db_->batch_labels().Put(other_settings, 1));
  AR3L_ASSERT_OK_AND_ASSIGN(auto states, db_->batch_labels().States("a"));
  ASSERT_EQ(states.size(), 5u);
  EXPECT_EQ(states.at("1").status, BatchItemStatus::kLabelled);
  EXPECT_EQ(states.at("3").status, BatchItemStatus::kInvalid);
  EXPECT_EQ(states.at("4").status, BatchItemStatus::kFailed);
  EXPECT_EQ(states.at("1").settings, "fp-1");
  EXPECT_EQ(states.at("5").settings, "fp-2");
  AR3L_ASSERT_OK_AND_ASSIGN(BatchStatusCounts counts, db_->batch_labels().Count("a"));
  EXPECT_EQ(counts.labelled, 3);
  EXPECT_EQ(counts.invalid, 1);
  EXPECT_EQ(counts.failed, 1);
  AR3L_ASSERT_OK_AND_ASSIGN(counts, db_->batch_labels().Count("none"));
  EXPECT_EQ(counts.total(), 0);
}

TEST_F(StorageBatchLabelsTest, BadRowsAreInvalidArgument) {
  BatchLabelRow row = Row("", "k", BatchItemStatus::kLabelled);
  AR3L_EXPECT_CODE(db_->batch_labels().Put(row, 1), StatusCode::kInvalidArgument);
  row = Row("j", "", BatchItemStatus::kLabelled);
  AR3L_EXPECT_CODE(db_->batch_labels().Put(row, 1), StatusCode::kInvalidArgument);
  row = Row("j", "k", BatchItemStatus::kLabelled);
  row.label = 2;
  AR3L_EXPECT_CODE(db_->batch_labels().Put(row, 1), StatusCode::kInvalidArgument);
  row = Row("j", "k", BatchItemStatus::kLabelled);
  row.truth = -2;
  AR3L_EXPECT_CODE(db_->batch_labels().Put(row, 1), StatusCode::kInvalidArgument);
  row = Row("j", "k", BatchItemStatus::kLabelled);
  row.label.reset();  // labelled without a label
  AR3L_EXPECT_CODE(db_->batch_labels().Put(row, 1), StatusCode::kInvalidArgument);
  row = Row("j", "k", BatchItemStatus::kInvalid);
  row.label = 0;  // invalid with a label
  AR3L_EXPECT_CODE(db_->batch_labels().Put(row, 1), StatusCode::kInvalidArgument);
  row = Row("j", "k", BatchItemStatus::kLabelled);
  row.input_tokens = -1;
  AR3L_EXPECT_CODE(db_->batch_labels().Put(row, 1), StatusCode::kInvalidArgument);
  row = Row("j", "k", BatchItemStatus::kLabelled);
  row.model = std::string(1000, 'm');
  AR3L_EXPECT_CODE(db_->batch_labels().Put(row, 1), StatusCode::kInvalidArgument);
  AR3L_ASSERT_OK_AND_ASSIGN(BatchStatusCounts counts, db_->batch_labels().Count("j"));
  EXPECT_EQ(counts.total(), 0);
}

TEST_F(StorageBatchLabelsTest, PushesAreTrackedPerDestination) {
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("a", "1", BatchItemStatus::kLabelled), 1));
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("a", "2", BatchItemStatus::kLabelled), 1));
  AR3L_ASSERT_OK(db_->batch_labels().MarkPushed("a", {{"1", 10}, {"2", 11}}, "host:1/s1", 5));
  AR3L_ASSERT_OK(db_->batch_labels().MarkPushed("a", {{"2", 12}}, "host:1/s2", 5));
  AR3L_ASSERT_OK(db_->batch_labels().MarkPushed("a", {{"2", 13}}, "host:1/s2", 6));  // again
  AR3L_ASSERT_OK_AND_ASSIGN(auto s1, db_->batch_labels().PushedKeys("a", "host:1/s1"));
  AR3L_ASSERT_OK_AND_ASSIGN(auto s2, db_->batch_labels().PushedKeys("a", "host:1/s2"));
  AR3L_ASSERT_OK_AND_ASSIGN(auto other, db_->batch_labels().PushedKeys("b", "host:1/s1"));
  EXPECT_EQ(s1.size(), 2u);
  EXPECT_EQ(s2.size(), 1u);
  EXPECT_EQ(s2.count("2"), 1u);
  EXPECT_TRUE(other.empty());
}

TEST_F(StorageBatchLabelsTest, ReplacingARowKeepsItsPushes) {
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("a", "1", BatchItemStatus::kLabelled), 1));
  AR3L_ASSERT_OK(db_->batch_labels().MarkPushed("a", {{"1", 10}}, "dest", 5));
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("a", "1", BatchItemStatus::kLabelled), 2));
  AR3L_ASSERT_OK_AND_ASSIGN(auto keys, db_->batch_labels().PushedKeys("a", "dest"));
  EXPECT_EQ(keys.size(), 1u);
}

TEST_F(StorageBatchLabelsTest, PushOfAnUnknownItemRecordsNothing) {
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("a", "1", BatchItemStatus::kLabelled), 1));
  AR3L_EXPECT_CODE(db_->batch_labels().MarkPushed("a", {{"1", 10}, {"nope", 11}}, "dest", 5),
                   StatusCode::kNotFound);
  AR3L_ASSERT_OK_AND_ASSIGN(auto keys, db_->batch_labels().PushedKeys("a", "dest"));
  EXPECT_TRUE(keys.empty());
  AR3L_EXPECT_CODE(db_->batch_labels().MarkPushed("a", {{"1", 10}}, "", 5),
                   StatusCode::kInvalidArgument);
}

TEST_F(StorageBatchLabelsTest, RowsSurviveReopening) {
  AR3L_ASSERT_OK(db_->batch_labels().Put(Row("a", "1", BatchItemStatus::kLabelled), 1));
  db_.reset();
  std::unique_ptr<Database> reopened = OpenAgain();
  ASSERT_NE(reopened, nullptr);
  AR3L_ASSERT_OK_AND_ASSIGN(BatchStatusCounts counts, reopened->batch_labels().Count("a"));
  EXPECT_EQ(counts.labelled, 1);
}

// A database written by a build that only knew migration 1 is upgraded in place: its data
// stays and the batch tables appear.
TEST(StorageBatchLabelsMigrationTest, VersionOneDatabaseIsUpgraded) {
  testing::TempDir dir;
  const std::string path = dir.File("v1.db");
  {
    StatusOr<internal::SqliteHandle> handle = internal::OpenSqlite(path);
    ASSERT_TRUE(handle.ok()) << handle.status().ToString();
    internal::Connection conn(std::move(handle).value());
    const std::vector<internal::Migration> v1 = {internal::Migrations().front()};
    AR3L_ASSERT_OK(internal::Migrate(conn, v1));
    AR3L_ASSERT_OK(conn.ExecuteScript(
        "INSERT INTO sessions (id, goal, config, created_unix_ms) VALUES ('s1', 'g', '', 1)"));
  }
  AR3L_ASSERT_OK_AND_ASSIGN(std::unique_ptr<Database> db, Database::Open(path));
  AR3L_ASSERT_OK_AND_ASSIGN(DatabaseInfo info, db->Describe());
  EXPECT_EQ(info.schema_version, Database::LatestSchemaVersion());
  AR3L_ASSERT_OK_AND_ASSIGN(Session session, db->sessions().Get("s1"));
  EXPECT_EQ(session.goal, "g");
  AR3L_ASSERT_OK(db->batch_labels().Put(Row("a", "1", BatchItemStatus::kLabelled), 1));
}

}  // namespace
}  // namespace ar3l::storage

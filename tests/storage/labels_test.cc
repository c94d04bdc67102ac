// Label ingestion (idempotent by query id, per-item outcomes, batches) and incremental reads.
#include <gtest/gtest.h>

#include <vector>

#include "storage/database.h"
#include "tests/storage/test_support.h"

namespace ar3l::storage {
namespace {

using testing::ExpectSameFrame;
using testing::MakeLabelRecord;
using testing::MakeRawFrame;
using testing::StorageTest;

using Kind = LabelOutcome::Kind;

class StorageLabelsTest : public StorageTest {
 protected:
  DatabaseOptions Options() const override {
    DatabaseOptions options;
    options.max_query_attempts = 1;
    return options;
  }
  void SetUp() override {
    StorageTest::SetUp();
    CreateSession("s1");
  }
  int64_t FrameCount() {
    StatusOr<int64_t> count = db_->frames().CountForSession("s1");
    EXPECT_TRUE(count.ok()) << count.status().ToString();
    return count.ok() ? *count : -1;
  }
};

TEST_F(StorageLabelsTest, LabelForQueryIsAcceptedAndMarksItLabelled) {
  const int64_t query_id = CreateQuery("s1", 1);
  AR3L_ASSERT_OK_AND_ASSIGN(Query query, db_->queries().Get(query_id));
  const LabelRecord record = MakeLabelRecord(1);
  AR3L_ASSERT_OK_AND_ASSIGN(LabelOutcome outcome,
                            db_->labels().InsertForQuery(query_id, record, 900));
  EXPECT_EQ(outcome.kind, Kind::kAccepted) << outcome.reason;
  AR3L_ASSERT_OK_AND_ASSIGN(StoredLabel label, db_->labels().Get(outcome.label_id));
  EXPECT_EQ(label.query_id, query_id);
  EXPECT_EQ(label.session_id, "s1");
  EXPECT_EQ(label.first_frame_id, query.first_frame_id);
  EXPECT_EQ(label.second_frame_id, query.second_frame_id);
  EXPECT_EQ(label.record.label, 1);
  EXPECT_EQ(label.record.source_backend, record.source_backend);
  EXPECT_EQ(label.record.model, record.model);
  EXPECT_EQ(label.record.prompt_style, record.prompt_style);
  EXPECT_EQ(label.record.raw_answer, record.raw_answer);
  EXPECT_EQ(label.record.latency_ms, record.latency_ms);
  EXPECT_EQ(label.record.input_tokens, record.input_tokens);
  EXPECT_EQ(label.record.output_tokens, record.output_tokens);
  EXPECT_EQ(label.created_unix_ms, 900);
  AR3L_ASSERT_OK_AND_ASSIGN(query, db_->queries().Get(query_id));
  EXPECT_EQ(query.status, QueryStatus::kLabelled);
}

TEST_F(StorageLabelsTest, SecondLabelForAQueryIsADuplicateAndChangesNothing) {
  const int64_t query_id = CreateQuery("s1", 1);
  AR3L_ASSERT_OK_AND_ASSIGN(LabelOutcome first,
                            db_->labels().InsertForQuery(query_id, MakeLabelRecord(1), 1));
  ASSERT_EQ(first.kind, Kind::kAccepted);
  AR3L_ASSERT_OK_AND_ASSIGN(LabelOutcome second,
                            db_->labels().InsertForQuery(query_id, MakeLabelRecord(-1), 2));
  EXPECT_EQ(second.kind, Kind::kDuplicate);
  EXPECT_EQ(second.label_id, first.label_id);
  AR3L_ASSERT_OK_AND_ASSIGN(StoredLabel label, db_->labels().Get(first.label_id));
  EXPECT_EQ(label.record.label, 1);
  EXPECT_EQ(label.created_unix_ms, 1);
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t count, db_->labels().CountForSession("s1"));
  EXPECT_EQ(count, 1);
}

TEST_F(StorageLabelsTest, UnknownQueryIdIsRejectedWithAReason) {
  AR3L_ASSERT_OK_AND_ASSIGN(LabelOutcome outcome,
                            db_->labels().InsertForQuery(4242, MakeLabelRecord(1), 1));
  EXPECT_EQ(outcome.kind, Kind::kRejected);
  EXPECT_NE(outcome.reason.find("unknown query id 4242"), std::string::npos) << outcome.reason;
}

TEST_F(StorageLabelsTest, LabelOutsideMinusOneToOneIsRejected) {
  const int64_t query_id = CreateQuery("s1", 1);
  for (int value : {2, -2, 100}) {
    AR3L_ASSERT_OK_AND_ASSIGN(LabelOutcome outcome,
                              db_->labels().InsertForQuery(query_id, MakeLabelRecord(value), 1));
    EXPECT_EQ(outcome.kind, Kind::kRejected);
    EXPECT_NE(outcome.reason.find("-1, 0 or 1"), std::string::npos) << outcome.reason;
  }
  AR3L_ASSERT_OK_AND_ASSIGN(Query query, db_->queries().Get(query_id));
  EXPECT_EQ(query.status, QueryStatus::kPending);
  // The query can still be labelled properly afterwards, with every valid value.
  AR3L_ASSERT_OK_AND_ASSIGN(LabelOutcome outcome,
                            db_->labels().InsertForQuery(query_id, MakeLabelRecord(-1), 1));
  EXPECT_EQ(outcome.kind, Kind::kAccepted);
}

TEST_F(StorageLabelsTest, LateLabelForAFailedQueryIsAccepted) {
  const int64_t query_id = CreateQuery("s1", 1);
  AR3L_ASSERT_OK_AND_ASSIGN(Query query, db_->queries().Fail(query_id, "timeout", 1));
  ASSERT_EQ(query.status, QueryStatus::kFailed);  // cap of 1 attempt
  AR3L_ASSERT_OK_AND_ASSIGN(LabelOutcome outcome,
                            db_->labels().InsertForQuery(query_id, MakeLabelRecord(0), 2));
  EXPECT_EQ(outcome.kind, Kind::kAccepted);
  AR3L_ASSERT_OK_AND_ASSIGN(query, db_->queries().Get(query_id));
  EXPECT_EQ(query.status, QueryStatus::kLabelled);
}

TEST_F(StorageLabelsTest, LabelForALeasedQueryEndsTheLease) {
  const int64_t query_id = CreateQuery("s1", 1);
  LeaseRequest request;
  request.max_queries = 1;
  request.lease_ms = 1000;
  AR3L_ASSERT_OK(db_->queries().Lease(request, 10));
  AR3L_ASSERT_OK(db_->labels().InsertForQuery(query_id, MakeLabelRecord(1), 20));
  AR3L_ASSERT_OK_AND_ASSIGN(Query query, db_->queries().Get(query_id));
  EXPECT_EQ(query.status, QueryStatus::kLabelled);
  EXPECT_FALSE(query.lease_deadline_unix_ms.has_value());
  // Expiry later must not resurrect it.
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t expired, db_->queries().ReclaimExpiredLeases(1'000'000));
  EXPECT_EQ(expired, 0);
}

TEST_F(StorageLabelsTest, InlinePairStoresBothFramesAndTheLabel) {
  const Frame first = MakeRawFrame(7);
  const Frame second = MakeRawFrame(8);
  AR3L_ASSERT_OK_AND_ASSIGN(LabelOutcome outcome,
                            db_->labels().InsertInline("s1", first, second, MakeLabelRecord(0), 5));
  ASSERT_EQ(outcome.kind, Kind::kAccepted) << outcome.reason;
  AR3L_ASSERT_OK_AND_ASSIGN(StoredLabel label, db_->labels().Get(outcome.label_id));
  EXPECT_FALSE(label.query_id.has_value());
  AR3L_ASSERT_OK_AND_ASSIGN(StoredFrame stored_first, db_->frames().Get(label.first_frame_id));
  ExpectSameFrame(first, stored_first.frame);
  EXPECT_EQ(FrameCount(), 2);
}

TEST_F(StorageLabelsTest, InlinePairProblemsAreRejectedAndLeaveNoRows) {
  AR3L_ASSERT_OK_AND_ASSIGN(
      LabelOutcome outcome,
      db_->labels().InsertInline("ghost", MakeRawFrame(1), MakeRawFrame(2), MakeLabelRecord(1), 1));
  EXPECT_EQ(outcome.kind, Kind::kRejected);
  EXPECT_NE(outcome.reason.find("session 'ghost' not found"), std::string::npos) << outcome.reason;

  Frame bad = MakeRawFrame(2);
  bad.width = 5;  // data no longer matches 5x3x3
  AR3L_ASSERT_OK_AND_ASSIGN(
      outcome, db_->labels().InsertInline("s1", MakeRawFrame(1), bad, MakeLabelRecord(1), 1));
  EXPECT_EQ(outcome.kind, Kind::kRejected);
  AR3L_ASSERT_OK_AND_ASSIGN(
      outcome,
      db_->labels().InsertInline("s1", MakeRawFrame(1), MakeRawFrame(2), MakeLabelRecord(3), 1));
  EXPECT_EQ(outcome.kind, Kind::kRejected);
  EXPECT_EQ(FrameCount(), 0);
}

TEST_F(StorageLabelsTest, BatchForQueriesReportsEachItemInOrder) {
  const int64_t q1 = CreateQuery("s1", 1);
  const int64_t q2 = CreateQuery("s1", 2);
  const std::vector<QueryLabel> batch = {
      {q1, MakeLabelRecord(1)}, {777, MakeLabelRecord(1)}, {q1, MakeLabelRecord(0)},
      {q2, MakeLabelRecord(5)}, {q2, MakeLabelRecord(-1)},
  };
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LabelOutcome> outcomes,
                            db_->labels().InsertForQueries(batch, 10));
  ASSERT_EQ(outcomes.size(), batch.size());
  EXPECT_EQ(outcomes[0].kind, Kind::kAccepted);
  EXPECT_EQ(outcomes[1].kind, Kind::kRejected);
  EXPECT_EQ(outcomes[2].kind, Kind::kDuplicate);  // duplicate within the same batch
  EXPECT_EQ(outcomes[2].label_id, outcomes[0].label_id);
  EXPECT_EQ(outcomes[3].kind, Kind::kRejected);
  EXPECT_EQ(outcomes[4].kind, Kind::kAccepted);
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t count, db_->labels().CountForSession("s1"));
  EXPECT_EQ(count, 2);
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LabelOutcome> replay,
                            db_->labels().InsertForQueries(batch, 11));
  EXPECT_EQ(replay[0].kind, Kind::kDuplicate);
  EXPECT_EQ(replay[4].kind, Kind::kDuplicate);
}

TEST_F(StorageLabelsTest, InlineBatchRejectedItemLeavesNothingBehind) {
  std::vector<InlineLabel> batch(3);
  for (int i = 0; i < 3; ++i) {
    batch[i] = {"s1", MakeRawFrame(2 * i), MakeRawFrame(2 * i + 1), MakeLabelRecord(i - 1)};
  }
  batch[1].session_id = "ghost";
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LabelOutcome> outcomes,
                            db_->labels().InsertInlineBatch(batch, 10));
  ASSERT_EQ(outcomes.size(), 3u);
  EXPECT_EQ(outcomes[0].kind, Kind::kAccepted);
  EXPECT_EQ(outcomes[1].kind, Kind::kRejected);
  EXPECT_EQ(outcomes[2].kind, Kind::kAccepted);
  EXPECT_EQ(FrameCount(), 4);
}

TEST_F(StorageLabelsTest, MixedIngestBatchHandlesBothKinds) {
  const int64_t query_id = CreateQuery("s1", 1);
  std::vector<LabelSubmission> batch;
  batch.emplace_back(QueryLabel{query_id, MakeLabelRecord(1)});
  batch.emplace_back(InlineLabel{"s1", MakeRawFrame(10), MakeRawFrame(11), MakeLabelRecord(0)});
  batch.emplace_back(QueryLabel{query_id, MakeLabelRecord(1)});
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LabelOutcome> outcomes, db_->labels().Ingest(batch, 1));
  ASSERT_EQ(outcomes.size(), 3u);
  EXPECT_EQ(outcomes[0].kind, Kind::kAccepted);
  EXPECT_EQ(outcomes[1].kind, Kind::kAccepted);
  EXPECT_EQ(outcomes[2].kind, Kind::kDuplicate);
}

TEST_F(StorageLabelsTest, EmptyBatchesReturnNoOutcomes) {
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LabelOutcome> outcomes,
                            db_->labels().InsertForQueries({}, 1));
  EXPECT_TRUE(outcomes.empty());
  AR3L_ASSERT_OK_AND_ASSIGN(outcomes, db_->labels().InsertInlineBatch({}, 1));
  EXPECT_TRUE(outcomes.empty());
}

TEST_F(StorageLabelsTest, ListForSessionPagesThroughLabelsWithTheirFrames) {
  CreateSession("s2");
  constexpr int kLabels = 25;
  for (int i = 0; i < kLabels; ++i) {
    AR3L_ASSERT_OK(db_->labels().InsertInline("s1", MakeRawFrame(2 * i), MakeRawFrame(2 * i + 1),
                                              MakeLabelRecord(i % 3 - 1), i));
    AR3L_ASSERT_OK(
        db_->labels().InsertInline("s2", MakeRawFrame(1), MakeRawFrame(2), MakeLabelRecord(1), i));
  }
  std::vector<LabelledPair> all;
  int64_t after = 0;
  while (true) {
    AR3L_ASSERT_OK_AND_ASSIGN(std::vector<LabelledPair> page,
                              db_->labels().ListForSession("s1", after, 10));
    if (page.empty()) break;
    EXPECT_LE(page.size(), 10u);
    after = page.back().label.id;
    for (LabelledPair& pair : page) all.push_back(std::move(pair));
  }
  ASSERT_EQ(all.size(), static_cast<size_t>(kLabels));
  for (int i = 0; i < kLabels; ++i) {
    const LabelledPair& pair = all[i];
    if (i > 0) {
      EXPECT_GT(pair.label.id, all[i - 1].label.id);
    }
    EXPECT_EQ(pair.label.session_id, "s1");
    EXPECT_EQ(pair.label.record.label, i % 3 - 1);
    EXPECT_EQ(pair.first.id, pair.label.first_frame_id);
    EXPECT_EQ(pair.second.id, pair.label.second_frame_id);
    ExpectSameFrame(MakeRawFrame(2 * i), pair.first.frame);
    ExpectSameFrame(MakeRawFrame(2 * i + 1), pair.second.frame);
  }
  AR3L_ASSERT_OK_AND_ASSIGN(int64_t count, db_->labels().CountForSession("s1"));
  EXPECT_EQ(count, kLabels);
}

TEST_F(StorageLabelsTest, ListAndCountCheckTheirArguments) {
  AR3L_EXPECT_CODE(db_->labels().ListForSession("s1", 0, 0), StatusCode::kInvalidArgument);
  AR3L_EXPECT_CODE(db_->labels().ListForSession("s1", 0, LabelRepository::kMaxListLimit + 1),
                   StatusCode::kInvalidArgument);
  AR3L_EXPECT_CODE(db_->labels().ListForSession("ghost", 0, 10), StatusCode::kNotFound);
  AR3L_EXPECT_CODE(db_->labels().CountForSession("ghost"), StatusCode::kNotFound);
  AR3L_EXPECT_CODE(db_->labels().Get(31337), StatusCode::kNotFound);
}

}  // namespace
}  // namespace ar3l::storage

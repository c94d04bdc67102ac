// A person's labels (the inspector): labelling a free query, refusing one a labeler holds,
// overrules that keep the overruled label, and how training and listings read them.
#include <gtest/gtest.h>

#include <vector>

#include "storage/database.h"
#include "tests/storage/test_support.h"

namespace ar3l::storage {
namespace {

using testing::MakeLabelRecord;
using testing::StorageTest;

LabelRecord Human(int label) {
  LabelRecord record;
  record.label = label;
  record.source_backend = kHumanSource;
  record.model = "inspector";
  return record;
}

class HumanLabelsTest : public StorageTest {
 protected:
  void SetUp() override {
    StorageTest::SetUp();
    CreateSession("s1");
    CreateSession("s2");
  }
  LeaseRequest LeaseOne(const std::string& labeler) {
    LeaseRequest request;
    request.session_id = "s1";
    request.max_queries = 1;
    request.lease_ms = 1000;
    request.labeler_id = labeler;
    return request;
  }
};

TEST_F(HumanLabelsTest, PersonLabelsAPendingQuery) {
  const int64_t q = CreateQuery("s1", 1);
  AR3L_ASSERT_OK_AND_ASSIGN(StoredLabel label,
                            db_->labels().InsertHuman(q, Human(1), "inspector", 2000));
  EXPECT_EQ(label.query_id, q);
  EXPECT_EQ(label.record.source_backend, "human");
  EXPECT_FALSE(label.overrules_label_id.has_value());
  AR3L_ASSERT_OK_AND_ASSIGN(Query query, db_->queries().Get(q));
  EXPECT_EQ(query.status, QueryStatus::kLabelled);
  // A VLM's label arriving later is a duplicate: the person's stands.
  AR3L_ASSERT_OK_AND_ASSIGN(LabelOutcome late,
                            db_->labels().InsertForQuery(q, MakeLabelRecord(0), 2100));
  EXPECT_EQ(late.kind, LabelOutcome::Kind::kDuplicate);
  EXPECT_EQ(late.label_id, label.id);
}

TEST_F(HumanLabelsTest, AQueryALabelerHoldsIsRefusedUntilTheLeaseEnds) {
  const int64_t q = CreateQuery("s1", 1);
  AR3L_ASSERT_OK_AND_ASSIGN(auto leased, db_->queries().Lease(LeaseOne("vlm-1"), 5000));
  ASSERT_EQ(leased.size(), 1u);
  const Status held = db_->labels().InsertHuman(q, Human(1), "inspector", 5500).status();
  EXPECT_EQ(held.code(), StatusCode::kFailedPrecondition) << held.ToString();
  EXPECT_NE(held.message().find("vlm-1"), std::string::npos) << held.message();
  AR3L_ASSERT_OK_AND_ASSIGN(Query query, db_->queries().Get(q));
  EXPECT_EQ(query.status, QueryStatus::kLeased);  // nothing changed
  // The person's own lease does not count against them; an expired one does not either.
  AR3L_EXPECT_OK(db_->labels().InsertHuman(q, Human(0), "inspector", 6001));
}

TEST_F(HumanLabelsTest, TheInspectorsOwnLeaseIsItsToLabel) {
  const int64_t q = CreateQuery("s1", 1);
  AR3L_ASSERT_OK_AND_ASSIGN(auto leased, db_->queries().Lease(LeaseOne("inspector"), 5000));
  ASSERT_EQ(leased.size(), 1u);
  AR3L_EXPECT_OK(db_->labels().InsertHuman(q, Human(-1), "inspector", 5100));
}

TEST_F(HumanLabelsTest, LabelledQueryNeedsAnOverrule) {
  const int64_t q = CreateQuery("s1", 1);
  AR3L_ASSERT_OK(db_->labels().InsertForQuery(q, MakeLabelRecord(1), 1500));
  AR3L_EXPECT_CODE(db_->labels().InsertHuman(q, Human(0), "inspector", 2000),
                   StatusCode::kFailedPrecondition);
  const int64_t fresh = CreateQuery("s1", 2);
  AR3L_EXPECT_CODE(db_->labels().InsertOverrule(fresh, Human(0), 2000),
                   StatusCode::kFailedPrecondition);
  AR3L_EXPECT_CODE(db_->labels().InsertOverrule(999, Human(0), 2000), StatusCode::kNotFound);
  AR3L_EXPECT_CODE(db_->labels().InsertHuman(999, Human(0), "inspector", 2000),
                   StatusCode::kNotFound);
  AR3L_EXPECT_CODE(db_->labels().InsertHuman(fresh, Human(5), "inspector", 2000),
                   StatusCode::kInvalidArgument);
}

TEST_F(HumanLabelsTest, OverruleKeepsTheVlmLabelAndTrainingReadsItAfter) {
  const int64_t q = CreateQuery("s1", 1);
  AR3L_ASSERT_OK_AND_ASSIGN(LabelOutcome vlm,
                            db_->labels().InsertForQuery(q, MakeLabelRecord(1), 1500));
  AR3L_ASSERT_OK_AND_ASSIGN(StoredLabel first, db_->labels().InsertOverrule(q, Human(0), 2000));
  AR3L_ASSERT_OK_AND_ASSIGN(StoredLabel second, db_->labels().InsertOverrule(q, Human(-1), 2100));
  EXPECT_FALSE(first.query_id.has_value());
  EXPECT_EQ(first.overrules_label_id, vlm.label_id);
  EXPECT_EQ(second.overrules_label_id, vlm.label_id);  // always the query's own label

  AR3L_ASSERT_OK_AND_ASSIGN(StoredLabel kept, db_->labels().Get(vlm.label_id));
  EXPECT_EQ(kept.record.label, 1);  // the audit trail: the VLM's label is unchanged
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<StoredLabel> history, db_->labels().ListForQuery(q));
  ASSERT_EQ(history.size(), 3u);
  EXPECT_EQ(history[0].id, vlm.label_id);
  EXPECT_EQ(history[1].id, first.id);
  EXPECT_EQ(history[2].id, second.id);

  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<TrainingLabelRef> refs,
                            db_->labels().ListTrainingRefs("s1", 0, 100));
  ASSERT_EQ(refs.size(), 3u);
  EXPECT_FALSE(refs[0].overrules_label_id.has_value());
  for (int i : {1, 2}) {
    EXPECT_EQ(refs[i].overrules_label_id, vlm.label_id);
    EXPECT_EQ(refs[i].query_id, q);  // the pair's query: the same audit-set membership
    EXPECT_EQ(refs[i].first_frame_id, refs[0].first_frame_id);
    EXPECT_EQ(refs[i].second_frame_id, refs[0].second_frame_id);
  }
  EXPECT_EQ(refs[2].label, -1);
}

TEST_F(HumanLabelsTest, ListingFiltersByStatusLabelSourceAndPages) {
  std::vector<int64_t> ids;
  for (int i = 0; i < 5; ++i) ids.push_back(CreateQuery("s1", i + 1));
  CreateQuery("s2", 9);  // another session's query never shows
  AR3L_ASSERT_OK(db_->labels().InsertForQuery(ids[0], MakeLabelRecord(1), 1500));
  AR3L_ASSERT_OK(db_->labels().InsertForQuery(ids[1], MakeLabelRecord(0), 1500));
  AR3L_ASSERT_OK(db_->labels().InsertOverrule(ids[1], Human(1), 1600));

  QueryListFilter all;
  all.limit = 2;
  AR3L_ASSERT_OK_AND_ASSIGN(std::vector<Query> page, db_->queries().ListForSession("s1", all));
  ASSERT_EQ(page.size(), 2u);
  EXPECT_EQ(page[0].id, ids[4]);  // newest first
  EXPECT_EQ(page[1].id, ids[3]);
  all.before_id = page[1].id;
  AR3L_ASSERT_OK_AND_ASSIGN(page, db_->queries().ListForSession("s1", all));
  ASSERT_EQ(page.size(), 2u);
  EXPECT_EQ(page[0].id, ids[2]);

  QueryListFilter pending;
  pending.status = QueryStatus::kPending;
  AR3L_ASSERT_OK_AND_ASSIGN(page, db_->queries().ListForSession("s1", pending));
  EXPECT_EQ(page.size(), 3u);

  QueryListFilter human;
  human.source = "human";
  AR3L_ASSERT_OK_AND_ASSIGN(page, db_->queries().ListForSession("s1", human));
  ASSERT_EQ(page.size(), 1u);
  EXPECT_EQ(page[0].id, ids[1]);  // through its overrule

  QueryListFilter second_better;
  second_better.label = 1;
  AR3L_ASSERT_OK_AND_ASSIGN(page, db_->queries().ListForSession("s1", second_better));
  EXPECT_EQ(page.size(), 2u);  // its own label or an overrule's

  QueryListFilter bad;
  bad.limit = 0;
  AR3L_EXPECT_CODE(db_->queries().ListForSession("s1", bad), StatusCode::kInvalidArgument);
  AR3L_EXPECT_CODE(db_->queries().ListForSession("nope", all), StatusCode::kNotFound);
}

}  // namespace
}  // namespace ar3l::storage

#include <gtest/gtest.h>

#include <optional>

#include "storage/database.h"
#include "tests/storage/test_support.h"

namespace ar3l::storage {
namespace {

using testing::StorageTest;

VlmCacheEntry Entry(const std::string& answer) {
  VlmCacheEntry entry;
  entry.answer = answer;
  entry.backend = "gemini";
  entry.model = "gemini-2.0-flash";
  entry.input_tokens = 1200;
  entry.output_tokens = 7;
  return entry;
}

class StorageVlmCacheTest : public StorageTest {};

TEST_F(StorageVlmCacheTest, MissIsNullopt) {
  AR3L_ASSERT_OK_AND_ASSIGN(std::optional<VlmCacheEntry> entry, db_->vlm_cache().Get("k"));
  EXPECT_FALSE(entry.has_value());
}

TEST_F(StorageVlmCacheTest, PutThenGetRoundTripsAndCountsHits) {
  AR3L_ASSERT_OK(db_->vlm_cache().Put("k", Entry("Image 2"), 55));
  AR3L_ASSERT_OK_AND_ASSIGN(std::optional<VlmCacheEntry> entry, db_->vlm_cache().Get("k"));
  ASSERT_TRUE(entry.has_value());
  EXPECT_EQ(entry->answer, "Image 2");
  EXPECT_EQ(entry->backend, "gemini");
  EXPECT_EQ(entry->model, "gemini-2.0-flash");
  EXPECT_EQ(entry->input_tokens, 1200);
  EXPECT_EQ(entry->output_tokens, 7);
  EXPECT_EQ(entry->created_unix_ms, 55);
  EXPECT_EQ(entry->hits, 1);
  AR3L_ASSERT_OK_AND_ASSIGN(entry, db_->vlm_cache().Get("k"));
  ASSERT_TRUE(entry.has_value());
  EXPECT_EQ(entry->hits, 2);
}

TEST_F(StorageVlmCacheTest, PutReplacesTheEntryAndKeepsItsHits) {
  AR3L_ASSERT_OK(db_->vlm_cache().Put("k", Entry("Image 1"), 1));
  AR3L_ASSERT_OK(db_->vlm_cache().Get("k"));
  AR3L_ASSERT_OK(db_->vlm_cache().Put("k", Entry("Image 2"), 2));
  AR3L_ASSERT_OK_AND_ASSIGN(std::optional<VlmCacheEntry> entry, db_->vlm_cache().Get("k"));
  ASSERT_TRUE(entry.has_value());
  EXPECT_EQ(entry->answer, "Image 2");
  EXPECT_EQ(entry->created_unix_ms, 2);
  EXPECT_EQ(entry->hits, 2);
}

TEST_F(StorageVlmCacheTest, EmptyKeyAndBadEntriesAreInvalidArgument) {
  AR3L_EXPECT_CODE(db_->vlm_cache().Get(""), StatusCode::kInvalidArgument);
  AR3L_EXPECT_CODE(db_->vlm_cache().Put("", Entry("x"), 1), StatusCode::kInvalidArgument);
  VlmCacheEntry negative = Entry("x");
  negative.input_tokens = -1;
  AR3L_EXPECT_CODE(db_->vlm_cache().Put("k", negative, 1), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace ar3l::storage

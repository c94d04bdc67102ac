// Shared helpers of the storage tests: a unique temporary directory per test, sample
// records, and assertions over ar3l::Status.
#pragma once

#include <gtest/gtest.h>

#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>

#include "common/status.h"
#include "storage/database.h"

namespace ar3l::storage::testing {

inline Status ToStatus(const Status& status) { return status; }
template <typename T>
Status ToStatus(const StatusOr<T>& status_or) {
  return status_or.status();
}

}  // namespace ar3l::storage::testing

#define AR3L_EXPECT_OK(expr)                                                 \
  do {                                                                       \
    const ::ar3l::Status ar3l_s_ = ::ar3l::storage::testing::ToStatus(expr); \
    EXPECT_TRUE(ar3l_s_.ok()) << ar3l_s_.ToString();                         \
  } while (0)
#define AR3L_ASSERT_OK(expr)                                                 \
  do {                                                                       \
    const ::ar3l::Status ar3l_s_ = ::ar3l::storage::testing::ToStatus(expr); \
    ASSERT_TRUE(ar3l_s_.ok()) << ar3l_s_.ToString();                         \
  } while (0)
#define AR3L_EXPECT_CODE(expr, expected_code)                                \
  do {                                                                       \
    const ::ar3l::Status ar3l_s_ = ::ar3l::storage::testing::ToStatus(expr); \
    EXPECT_EQ(ar3l_s_.code(), expected_code) << ar3l_s_.ToString();          \
  } while (0)
// Asserts `expr` (a StatusOr) is OK and moves its value into `lhs`.
#define AR3L_ASSERT_OK_AND_ASSIGN(lhs, expr) \
  AR3L_ASSERT_OK_AND_ASSIGN_IMPL(AR3L_TEST_CONCAT(ar3l_so_, __LINE__), lhs, expr)
#define AR3L_ASSERT_OK_AND_ASSIGN_IMPL(tmp, lhs, expr) \
  auto tmp = (expr);                                   \
  ASSERT_TRUE(tmp.ok()) << tmp.status().ToString();    \
  lhs = std::move(tmp).value()
#define AR3L_TEST_CONCAT(a, b) AR3L_TEST_CONCAT_INNER(a, b)
#define AR3L_TEST_CONCAT_INNER(a, b) a##b

namespace ar3l::storage::testing {

// A fresh directory under the system temp dir, removed with everything in it on destruction.
class TempDir {
 public:
  TempDir();
  ~TempDir();
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;

  const std::filesystem::path& path() const { return path_; }
  std::string File(const std::string& name) const { return (path_ / name).string(); }

 private:
  std::filesystem::path path_;
};

// A raw RGB frame whose pixels are derived from `seed`, so frames differ and round trips
// can be checked byte for byte.
Frame MakeRawFrame(int seed, int width = 4, int height = 3);
// A small fake PNG payload (storage does not decode images).
Frame MakePngFrame(int seed);
LabelRecord MakeLabelRecord(int label);
Session MakeSession(const std::string& id);

// Fails the test when two frames differ in any stored field.
void ExpectSameFrame(const Frame& expected, const Frame& actual);

// A test with its own temporary directory and a database opened in it.
class StorageTest : public ::testing::Test {
 protected:
  void SetUp() override;
  // Opens another connection to the same file.
  std::unique_ptr<Database> OpenAgain(const DatabaseOptions& options = {});
  // Creates session `id`; fails the test on error.
  void CreateSession(const std::string& id);
  // Creates a pending query over two fresh frames; returns its id (0 on failure).
  int64_t CreateQuery(const std::string& session_id, int seed, int64_t now_ms = 1000);

  virtual DatabaseOptions Options() const { return DatabaseOptions(); }

  TempDir temp_dir_;
  std::string db_path_;
  std::unique_ptr<Database> db_;
};

}  // namespace ar3l::storage::testing

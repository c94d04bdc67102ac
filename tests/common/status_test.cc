#include "common/status.h"

#include <gtest/gtest.h>

#include <memory>
#include <string>

namespace ar3l {
namespace {

StatusOr<int> Half(int x) {
  if (x % 2 != 0) return InvalidArgumentError("x: " + std::to_string(x) + " is odd");
  return x / 2;
}

// Declares the result.
StatusOr<int> Quarter(int x) {
  AR3L_ASSIGN_OR_RETURN(const int half, Half(x));
  AR3L_ASSIGN_OR_RETURN(int quarter, Half(half));
  return quarter;
}

// Assigns to an existing variable; move-only values move.
Status Boxed(int x, std::unique_ptr<int>* out) {
  auto make = [](int v) -> StatusOr<std::unique_ptr<int>> {
    if (v < 0) return OutOfRangeError("negative");
    return std::make_unique<int>(v);
  };
  AR3L_ASSIGN_OR_RETURN(*out, make(x));
  return Status::Ok();
}

int prefix_evaluations = 0;
std::string Where(int i) {
  ++prefix_evaluations;
  return "labels[" + std::to_string(i) + "]";
}

Status CheckWithPrefix(int x) {
  AR3L_RETURN_IF_ERROR_WITH_PREFIX(Half(x).status(), Where(3));
  return Status::Ok();
}

TEST(StatusTest, WithPrefixKeepsTheCode) {
  const Status status = NotFoundError("unknown query id 7").WithPrefix("labels[3]");
  EXPECT_EQ(status.code(), StatusCode::kNotFound);
  EXPECT_EQ(status.message(), "labels[3]: unknown query id 7");
  EXPECT_TRUE(Status::Ok().WithPrefix("labels[3]").ok());
  EXPECT_EQ(Status::Ok().WithPrefix("labels[3]").message(), "");
}

TEST(StatusTest, AssignOrReturnDeclaresAndReturnsTheError) {
  const StatusOr<int> ok = Quarter(12);
  ASSERT_TRUE(ok.ok());
  EXPECT_EQ(*ok, 3);
  const StatusOr<int> odd = Quarter(6);  // 6 / 2 = 3 is odd
  ASSERT_FALSE(odd.ok());
  EXPECT_EQ(odd.status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(odd.status().message(), "x: 3 is odd");
  EXPECT_EQ(Quarter(5).status().message(), "x: 5 is odd");
}

TEST(StatusTest, AssignOrReturnAssignsMoveOnlyValues) {
  std::unique_ptr<int> out;
  ASSERT_TRUE(Boxed(4, &out).ok());
  ASSERT_NE(out, nullptr);
  EXPECT_EQ(*out, 4);
  const Status error = Boxed(-1, &out);
  EXPECT_EQ(error.code(), StatusCode::kOutOfRange);
  EXPECT_EQ(error.message(), "negative");
  EXPECT_EQ(*out, 4);  // unchanged on error
}

TEST(StatusTest, ReturnIfErrorWithPrefixPrefixesOnlyErrors) {
  prefix_evaluations = 0;
  EXPECT_TRUE(CheckWithPrefix(4).ok());
  EXPECT_EQ(prefix_evaluations, 0);  // the prefix is built only for an error
  const Status error = CheckWithPrefix(5);
  EXPECT_EQ(error.code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(error.message(), "labels[3]: x: 5 is odd");
  EXPECT_EQ(prefix_evaluations, 1);
}

}  // namespace
}  // namespace ar3l

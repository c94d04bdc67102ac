// Error values shared by every layer below the network front ends. The codes mirror the
// canonical gRPC codes so a handler maps them one to one; nothing here depends on gRPC.
#pragma once

#include <string>
#include <utility>
#include <variant>

namespace ar3l {

enum class StatusCode {
  kOk = 0,
  kCancelled = 1,
  kUnknown = 2,
  kInvalidArgument = 3,
  kDeadlineExceeded = 4,
  kNotFound = 5,
  kAlreadyExists = 6,
  kPermissionDenied = 7,
  kResourceExhausted = 8,
  kFailedPrecondition = 9,
  kAborted = 10,
  kOutOfRange = 11,
  kUnimplemented = 12,
  kInternal = 13,
  kUnavailable = 14,
  kDataLoss = 15,
  kUnauthenticated = 16,
};

const char* StatusCodeName(StatusCode code);

class [[nodiscard]] Status {
 public:
  Status() = default;
  Status(StatusCode code, std::string message) : code_(code), message_(std::move(message)) {}

  static Status Ok() { return Status(); }
  bool ok() const { return code_ == StatusCode::kOk; }
  StatusCode code() const { return code_; }
  const std::string& message() const { return message_; }
  // "INVALID_ARGUMENT: frame: 10 bytes, expected 12 (2x2x3)"
  std::string ToString() const;
  // The same code with `prefix` in front of the message: "prefix: message". OK stays OK.
  Status WithPrefix(const std::string& prefix) const;

 private:
  StatusCode code_ = StatusCode::kOk;
  std::string message_;
};

inline Status InvalidArgumentError(std::string m) {
  return {StatusCode::kInvalidArgument, std::move(m)};
}
inline Status NotFoundError(std::string m) { return {StatusCode::kNotFound, std::move(m)}; }
inline Status AlreadyExistsError(std::string m) {
  return {StatusCode::kAlreadyExists, std::move(m)};
}
inline Status FailedPreconditionError(std::string m) {
  return {StatusCode::kFailedPrecondition, std::move(m)};
}
inline Status ResourceExhaustedError(std::string m) {
  return {StatusCode::kResourceExhausted, std::move(m)};
}
inline Status OutOfRangeError(std::string m) { return {StatusCode::kOutOfRange, std::move(m)}; }
inline Status InternalError(std::string m) { return {StatusCode::kInternal, std::move(m)}; }
inline Status UnavailableError(std::string m) { return {StatusCode::kUnavailable, std::move(m)}; }
inline Status DataLossError(std::string m) { return {StatusCode::kDataLoss, std::move(m)}; }
inline Status CancelledError(std::string m) { return {StatusCode::kCancelled, std::move(m)}; }
inline Status DeadlineExceededError(std::string m) {
  return {StatusCode::kDeadlineExceeded, std::move(m)};
}

// A value or the reason there is none. Accessing value() of an error is a programming error.
template <typename T>
class [[nodiscard]] StatusOr {
 public:
  StatusOr(Status status) : state_(std::move(status)) {}  // NOLINT: implicit by design
  StatusOr(T value) : state_(std::move(value)) {}         // NOLINT: implicit by design

  bool ok() const { return std::holds_alternative<T>(state_); }
  Status status() const { return ok() ? Status::Ok() : std::get<Status>(state_); }
  T& value() & { return std::get<T>(state_); }
  const T& value() const& { return std::get<T>(state_); }
  T&& value() && { return std::get<T>(std::move(state_)); }
  T& operator*() & { return value(); }
  const T& operator*() const& { return value(); }
  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }

 private:
  std::variant<Status, T> state_;
};

}  // namespace ar3l

// Returns early from the enclosing function when `expr` (a Status) is an error.
#define AR3L_RETURN_IF_ERROR(expr)               \
  do {                                           \
    ::ar3l::Status ar3l_status_ = (expr);        \
    if (!ar3l_status_.ok()) return ar3l_status_; \
  } while (0)

// The same, with `prefix` (evaluated only on error) in front of the message:
// AR3L_RETURN_IF_ERROR_WITH_PREFIX(Check(x), "labels[3]") returns "labels[3]: <message>".
#define AR3L_RETURN_IF_ERROR_WITH_PREFIX(expr, prefix)              \
  do {                                                              \
    ::ar3l::Status ar3l_status_ = (expr);                           \
    if (!ar3l_status_.ok()) return ar3l_status_.WithPrefix(prefix); \
  } while (0)

// `lhs` (a declaration such as `auto x` or `std::string x`, or an lvalue) = the value of
// `expr` (a StatusOr); returns its status from the enclosing function when it is an error.
// One per line (the temporary is named after the line).
#define AR3L_ASSIGN_OR_RETURN(lhs, expr) \
  AR3L_ASSIGN_OR_RETURN_IMPL_(AR3L_STATUS_CONCAT_(ar3l_status_or_, __LINE__), lhs, expr)
#define AR3L_ASSIGN_OR_RETURN_IMPL_(status_or, lhs, expr) \
  auto status_or = (expr);                                \
  if (!status_or.ok()) return status_or.status();         \
  lhs = std::move(status_or).value()
#define AR3L_STATUS_CONCAT_(a, b) AR3L_STATUS_CONCAT_INNER_(a, b)
#define AR3L_STATUS_CONCAT_INNER_(a, b) a##b

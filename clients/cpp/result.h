// The error and result types of the AR3L C++ client: every call returns a Result<T> holding
// either its value or an Error with the gRPC status code and message. Nothing in the client
// throws or aborts on a server answer.
#pragma once

#include <grpcpp/support/status.h>

#include <cstdio>
#include <cstdlib>
#include <optional>
#include <string>
#include <utility>
#include <variant>

namespace ar3l::client {

// A failed call (its gRPC status), a failed item of a batch, or a problem the client found
// before sending anything (then the code says what kind, e.g. INVALID_ARGUMENT).
struct Error {
  grpc::StatusCode code = grpc::StatusCode::UNKNOWN;
  std::string message;

  // "NOT_FOUND: session \"x\" not found".
  std::string ToString() const;
  static Error FromStatus(const grpc::Status& status);
  // `code` is a google.rpc.Code number as carried by ar3l.v1.ItemError.
  static Error FromCode(int code, std::string message);
};

// The canonical name of a code, e.g. "INVALID_ARGUMENT".
const char* StatusCodeName(grpc::StatusCode code);

namespace internal {
[[noreturn]] inline void DieOnBadAccess(const Error& error) {
  std::fprintf(stderr, "ar3l::client::Result: value() of an error result: %s\n",
               error.ToString().c_str());
  std::abort();
}
}  // namespace internal

// Either a T or an Error. Check ok() before value(): value() of an error result is a
// programming error and aborts with the error's text.
template <typename T>
class [[nodiscard]] Result {
 public:
  Result(T value) : state_(std::move(value)) {}      // NOLINT: implicit by design
  Result(Error error) : state_(std::move(error)) {}  // NOLINT: implicit by design

  bool ok() const { return state_.index() == 0; }
  explicit operator bool() const { return ok(); }

  const T& value() const& {
    if (!ok()) Die();
    return std::get<0>(state_);
  }
  T& value() & {
    if (!ok()) Die();
    return std::get<0>(state_);
  }
  T&& value() && {
    if (!ok()) Die();
    return std::move(std::get<0>(state_));
  }
  const T& operator*() const& { return value(); }
  T& operator*() & { return value(); }
  T&& operator*() && { return std::move(*this).value(); }
  const T* operator->() const { return &value(); }
  T* operator->() { return &value(); }

  // The error; for an ok result an Error with code OK and an empty message.
  const Error& error() const { return ok() ? kNoError() : std::get<1>(state_); }

 private:
  [[noreturn]] void Die() const { internal::DieOnBadAccess(std::get<1>(state_)); }
  static const Error& kNoError() {
    static const Error none{grpc::StatusCode::OK, ""};
    return none;
  }

  std::variant<T, Error> state_;
};

// The result of a call that returns nothing but success.
template <>
class [[nodiscard]] Result<void> {
 public:
  Result() = default;
  Result(Error error) : error_(std::move(error)) {}  // NOLINT: implicit by design

  bool ok() const { return !error_.has_value(); }
  explicit operator bool() const { return ok(); }
  const Error& error() const {
    static const Error none{grpc::StatusCode::OK, ""};
    return error_ ? *error_ : none;
  }

 private:
  std::optional<Error> error_;
};

}  // namespace ar3l::client

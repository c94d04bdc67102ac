// Strict parsing of the numbers in stored config text (ModelConfig, SessionSettings): the
// whole value, read in the field's own type. What ToText wrote reads back exactly; anything
// else is refused with the field named, never wrapped, truncated or half-read, because a
// config that reads back differently, or not at all, breaks its session on the next restart.
#pragma once

#include <charconv>
#include <limits>
#include <string>
#include <system_error>
#include <type_traits>

#include "common/status.h"

namespace ar3l::reward {

// `what` starts the message, e.g. "model config". Integers: decimal digits with a '-' only for
// signed types (no spaces, no '+'), within T's range. Floating point: decimal or scientific,
// also "inf" and "nan" (the validators refuse those where they do not belong).
template <typename T>
StatusOr<T> ParseConfigNumber(const std::string& what, const std::string& key,
                              const std::string& value) {
  static_assert(std::is_arithmetic_v<T> && !std::is_same_v<T, bool>);
  T parsed{};
  const char* const end = value.data() + value.size();
  const std::from_chars_result result = std::from_chars(value.data(), end, parsed);
  const std::string field = what + ": " + key + "='" + value + "'";
  if (result.ec == std::errc::result_out_of_range) {
    if constexpr (std::is_integral_v<T>) {
      return InvalidArgumentError(field + " is out of range (" +
                                  std::to_string(std::numeric_limits<T>::min()) + ".." +
                                  std::to_string(std::numeric_limits<T>::max()) + ")");
    } else {
      return InvalidArgumentError(field + " is out of range");
    }
  }
  if (result.ec != std::errc() || result.ptr != end) {
    const char* expected = std::is_floating_point_v<T> ? "a number"
                           : std::is_signed_v<T>       ? "an integer"
                                                       : "an unsigned integer";
    return InvalidArgumentError(field + " is not " + expected);
  }
  return parsed;
}

}  // namespace ar3l::reward

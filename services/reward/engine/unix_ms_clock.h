// The engine's wall clock: Unix epoch milliseconds, for the times it writes to storage (query
// and checkpoint creation). Injectable so that tests can fix it.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>

namespace ar3l::reward {

using UnixMsClock = std::function<int64_t()>;  // Unix epoch milliseconds

inline int64_t SystemNowMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

}  // namespace ar3l::reward

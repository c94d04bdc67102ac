#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "common/status.h"
#include "storage/types.h"

namespace ar3l::storage {
namespace internal {
class SharedConnection;
}

// A stored frame without its pixels (for listing a session's frames).
struct FrameSummary {
  int64_t id = 0;
  std::string env_id;
  std::string episode_id;
  int64_t step = 0;
  std::optional<double> ground_truth;
};

// Observation frames (encoded images). Every method is safe to call from several threads.
class FrameRepository {
 public:
  explicit FrameRepository(internal::SharedConnection& shared) : shared_(shared) {}

  // Returns the new frame's id. INVALID_ARGUMENT for a malformed frame (see Frame), NOT_FOUND
  // when the session does not exist.
  StatusOr<int64_t> Insert(const std::string& session_id, const Frame& frame, int64_t now_ms);
  // NOT_FOUND when there is no such frame.
  StatusOr<StoredFrame> Get(int64_t frame_id);
  // NOT_FOUND when the session does not exist.
  StatusOr<int64_t> CountForSession(const std::string& session_id);
  // Every frame of the session, without pixels, in id order. NOT_FOUND when the session does
  // not exist.
  StatusOr<std::vector<FrameSummary>> ListForSession(const std::string& session_id);

 private:
  internal::SharedConnection& shared_;
};

}  // namespace ar3l::storage

#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "common/status.h"
#include "storage/types.h"

namespace ar3l::storage {
namespace internal {
class SharedConnection;
}

// Model checkpoints, one per (session, version). Every method is safe to call from several
// threads.
class CheckpointRepository {
 public:
  explicit CheckpointRepository(internal::SharedConnection& shared) : shared_(shared) {}

  // ALREADY_EXISTS when the session has this version, NOT_FOUND when the session does not
  // exist, INVALID_ARGUMENT for a negative version, an empty or oversized blob.
  Status Save(const std::string& session_id, int64_t version, const std::string& blob,
              const std::string& metrics, int64_t now_ms);
  // The highest version. NOT_FOUND when the session has none.
  StatusOr<Checkpoint> LoadLatest(const std::string& session_id);
  // NOT_FOUND when there is no such checkpoint.
  StatusOr<Checkpoint> Load(const std::string& session_id, int64_t version);
  // Without blobs, lowest version first. NOT_FOUND when the session does not exist.
  StatusOr<std::vector<CheckpointInfo>> ListVersions(const std::string& session_id);
  // Deletes all but the keep_newest_n highest versions; returns how many were deleted.
  // INVALID_ARGUMENT for a negative count, NOT_FOUND when the session does not exist.
  StatusOr<int64_t> Prune(const std::string& session_id, int keep_newest_n);

 private:
  internal::SharedConnection& shared_;
};

}  // namespace ar3l::storage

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

// Reward-service sessions. Every method is safe to call from several threads.
class SessionRepository {
 public:
  explicit SessionRepository(internal::SharedConnection& shared) : shared_(shared) {}

  // Stores a new session with model_version 0 and returns it as stored. INVALID_ARGUMENT for
  // an empty id or goal, ALREADY_EXISTS when the id is taken.
  StatusOr<Session> Create(const Session& session, int64_t now_ms);
  // NOT_FOUND when there is no such session.
  StatusOr<Session> Get(const std::string& id);
  // All sessions, oldest first.
  StatusOr<std::vector<Session>> List();
  // Removes the session and all its frames, queries, labels and checkpoints in one
  // transaction. NOT_FOUND when there is no such session.
  Status Delete(const std::string& id);
  // NOT_FOUND when there is no such session, INVALID_ARGUMENT for a negative version.
  Status SetModelVersion(const std::string& id, int64_t model_version);

 private:
  internal::SharedConnection& shared_;
};

}  // namespace ar3l::storage

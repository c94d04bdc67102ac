#pragma once

#include <cstdint>
#include <optional>
#include <string>

#include "common/status.h"
#include "storage/types.h"

namespace ar3l::storage {
namespace internal {
class SharedConnection;
}

// VLM answers keyed by a caller-built key (e.g. a hash of backend, model, prompt and images),
// so a repeated question costs nothing. Every method is safe to call from several threads.
class VlmCacheRepository {
 public:
  explicit VlmCacheRepository(internal::SharedConnection& shared) : shared_(shared) {}

  // The entry, with its hit count incremented; nullopt on a miss. INVALID_ARGUMENT for an
  // empty key.
  StatusOr<std::optional<VlmCacheEntry>> Get(const std::string& key);
  // Inserts or replaces the entry (the hit count is kept on replace). INVALID_ARGUMENT for
  // an empty key or oversized values.
  Status Put(const std::string& key, const VlmCacheEntry& entry, int64_t now_ms);

 private:
  internal::SharedConnection& shared_;
};

}  // namespace ar3l::storage

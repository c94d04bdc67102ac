// Sends a job's labelled items to a reward-service session as inline pairs (IngestLabels),
// with their images, in chunks. The server does not deduplicate inline pairs, so what it
// accepted is recorded in the labeler database (batch_pushes) and never sent there again.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "common/status.h"
#include "services/labeler/offline/pair_dataset.h"

namespace ar3l::storage {
class Database;
}

namespace ar3l::labeler {

struct PushOptions {
  std::string address;             // host:port of the reward server
  std::string session_id;          // the session that receives the pairs
  std::string auth_token;          // bearer token; empty = none
  size_t chunk_items = 64;         // labels per IngestLabels call (the server takes <= 1000)
  size_t chunk_bytes = 32u << 20;  // image bytes per call, under the 64 MiB message limit
};

struct PushSummary {
  uint64_t labelled = 0;        // labelled items of the job
  uint64_t already_pushed = 0;  // sent to this session before: skipped
  uint64_t accepted = 0;
  uint64_t rejected = 0;                // by the server, or images that could not be read
  std::vector<std::string> rejections;  // "key: reason", the first few
};

// The record of what went where: "<address>/<session>".
std::string PushDestination(const PushOptions& options);

// Pushes the job's labelled items not yet accepted by the destination. Errors: NOT_FOUND for
// an unknown session, the gRPC error of a failed call (what earlier chunks delivered stays
// recorded), or a database error.
StatusOr<PushSummary> PushJob(storage::Database& db, const std::string& job,
                              const ImageLoader& loader, const PushOptions& options);

}  // namespace ar3l::labeler

// How a Database is opened and what it accepts.
#pragma once

#include <chrono>
#include <cstddef>
#include <string>

namespace ar3l::storage {

// PRAGMA synchronous. FULL syncs the WAL on every commit, so an acknowledged label survives
// power loss; NORMAL survives a process crash but may lose the last commits on power loss.
enum class Synchronous { kOff, kNormal, kFull, kExtra };

// Inputs larger than these are rejected with INVALID_ARGUMENT before touching SQLite.
struct StorageLimits {
  size_t max_id_bytes = 256;                 // session ids, env/episode ids, labeler ids
  size_t max_text_bytes = 1 << 20;           // goals, configs, raw answers, metrics, cache entries
  size_t max_frame_bytes = 64u << 20;        // one encoded or raw frame
  size_t max_checkpoint_bytes = 512u << 20;  // one model checkpoint (SQLite's cap is ~1 GB)
};

struct DatabaseOptions {
  // How long a write waits for another connection's lock before failing with UNAVAILABLE.
  std::chrono::milliseconds busy_timeout{5000};
  Synchronous synchronous = Synchronous::kFull;
  // A query that failed or whose lease expired this many times is marked failed.
  int max_query_attempts = 3;
  StorageLimits limits;
  // When set (the program's name), Open first takes the exclusive "<path>.lock"
  // (storage/database_lock.h) for the Database's life: a second process opening the file
  // with a lock_owner fails with FAILED_PRECONDITION naming the first. Empty: no lock (tests,
  // and tools that read a database another process owns). Ignored for ":memory:".
  std::string lock_owner;
};

}  // namespace ar3l::storage

// Progress of a batch or eval run on stderr. On a terminal one line is redrawn in place
// ("eval 123/800  45.2/s  ETA 0:00:15  failed 0  invalid 2"); otherwise (logs, pipes) the
// same line is printed every `interval`, so logs stay readable. Thread-safe.
#pragma once

#include <chrono>
#include <cstdint>
#include <cstdio>
#include <string>

#include "common/mutex.h"

namespace ar3l::labeler {

class Progress {
 public:
  using Clock = std::chrono::steady_clock;

  // `total`: items this run will ask about. `interval` 0: no periodic lines off a terminal.
  Progress(std::string title, uint64_t total, bool terminal, std::chrono::seconds interval,
           std::FILE* out = stderr);

  // One item finished.
  void Count(bool failed, bool invalid);
  // Prints a line of its own (the redrawn line is cleared first and drawn again after).
  void Note(const std::string& line);
  // Redraws (terminal) or prints when the interval has passed; call it regularly.
  void Tick();
  // Clears the redrawn line for good; later output starts on a clean line.
  void Finish();

  // "eval 123/800  45.2/s  ETA 0:00:15  failed 0  invalid 2".
  std::string Line() const;
  double seconds() const;

  // Whether stderr is a terminal (what the commands pass as `terminal`).
  static bool StderrIsTerminal();

 private:
  std::string LineLocked(Clock::time_point now) const AR3L_REQUIRES(mutex_);
  void DrawLocked() AR3L_REQUIRES(mutex_);
  void ClearLocked() AR3L_REQUIRES(mutex_);

  const std::string title_;
  const uint64_t total_;
  const bool terminal_;
  const std::chrono::seconds interval_;
  std::FILE* const out_;
  const Clock::time_point start_;
  mutable Mutex mutex_;
  uint64_t done_ AR3L_GUARDED_BY(mutex_) = 0;
  uint64_t failed_ AR3L_GUARDED_BY(mutex_) = 0;
  uint64_t invalid_ AR3L_GUARDED_BY(mutex_) = 0;
  bool drawn_ AR3L_GUARDED_BY(mutex_) = false;
  bool finished_ AR3L_GUARDED_BY(mutex_) = false;
  Clock::time_point last_print_ AR3L_GUARDED_BY(mutex_);
};

// "1:02:03" (h:mm:ss) for a non-negative number of seconds.
std::string FormatDuration(double seconds);

}  // namespace ar3l::labeler

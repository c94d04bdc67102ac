// The peak resident memory of a process, to measure what one call allocated: VmHWM from
// /proc/<pid>/status, reset by writing "5" to /proc/<pid>/clear_refs (Linux >= 4.0).
// getrusage's ru_maxrss cannot be reset and also keeps the peak of threads that have exited.
#pragma once

#include <sys/types.h>

#include <cstdint>

namespace ar3l::testing {

// Bytes; -1 when /proc cannot be read. pid 0 = this process.
int64_t PeakResidentBytes(pid_t pid = 0);
// Sets the peak to the current resident memory; false when the kernel refuses.
bool ResetPeakResident(pid_t pid = 0);

}  // namespace ar3l::testing

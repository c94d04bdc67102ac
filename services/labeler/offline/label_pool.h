// Runs a job's items with N in flight: N worker threads, each taking the next item index as
// soon as it is free, until every index is taken or the job is stopped.
#pragma once

#include <cstddef>
#include <functional>

namespace ar3l::labeler {

// Calls `work(i)` once for each i in [0, count), in order of hand-out, on `threads` threads
// (at least 1, at most `count`). When `work` returns false no further index is handed out; the
// calls already running finish. Returns the number of indexes handed out.
size_t RunInParallel(size_t count, int threads, const std::function<bool(size_t)>& work);

}  // namespace ar3l::labeler

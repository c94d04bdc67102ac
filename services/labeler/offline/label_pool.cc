#include "services/labeler/offline/label_pool.h"

#include <algorithm>
#include <atomic>
#include <thread>
#include <vector>

namespace ar3l::labeler {

size_t RunInParallel(size_t count, int threads, const std::function<bool(size_t)>& work) {
  std::atomic<size_t> next{0};
  std::atomic<bool> stopped{false};
  std::atomic<size_t> handed_out{0};
  auto worker = [&] {
    while (!stopped.load()) {
      const size_t index = next.fetch_add(1);
      if (index >= count) return;
      handed_out.fetch_add(1);
      if (!work(index)) stopped.store(true);
    }
  };
  const size_t workers = std::min<size_t>(std::max(threads, 1), std::max<size_t>(count, 1));
  std::vector<std::thread> pool;
  pool.reserve(workers);
  for (size_t i = 0; i < workers; ++i) pool.emplace_back(worker);
  for (std::thread& thread : pool) thread.join();
  return handed_out.load();
}

}  // namespace ar3l::labeler

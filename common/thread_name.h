// Names a thread as top, perf and /proc/PID/task/TID/comm show it.
#pragma once

#include <pthread.h>

#include <thread>

namespace ar3l {

// Named by its creator, so the name is in place before anyone can look. Linux keeps at most
// 15 characters; longer names are cut there.
inline void NameThread(std::thread& thread, const char* name) {
  char shortened[16] = {};
  for (int i = 0; i < 15 && name[i] != '\0'; ++i) shortened[i] = name[i];
  pthread_setname_np(thread.native_handle(), shortened);
}

}  // namespace ar3l

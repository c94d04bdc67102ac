#include "services/server_support/mapped_file_fault.h"

#include <fcntl.h>
#include <signal.h>
#include <time.h>
#include <unistd.h>

#include <cstdint>
#include <cstring>

namespace ar3l {
namespace {

const char* g_component = "ar3l";

// Everything below runs in the signal handler: only async-signal-safe calls (open, read,
// write, clock_gettime, _exit), no allocation, fixed buffers.

struct Line {
  char text[1024];
  size_t size = 0;
  void Add(const char* s) {
    while (*s != '\0' && size < sizeof(text) - 2) text[size++] = *s++;
  }
  void AddQuoted(const char* s) {  // a JSON string body: quote and backslash escaped
    for (; *s != '\0' && size < sizeof(text) - 4; ++s) {
      const unsigned char c = static_cast<unsigned char>(*s);
      if (c == '"' || c == '\\') text[size++] = '\\';
      text[size++] = c < 0x20 ? '?' : static_cast<char>(c);
    }
  }
  void AddNumber(uint64_t n) {
    char digits[24];
    int count = 0;
    do {
      digits[count++] = static_cast<char>('0' + n % 10);
      n /= 10;
    } while (n != 0 && count < 24);
    while (count > 0 && size < sizeof(text) - 2) text[size++] = digits[--count];
  }
};

uint64_t ParseHex(const char*& p) {
  uint64_t value = 0;
  while (true) {
    const char c = *p;
    int digit;
    if (c >= '0' && c <= '9')
      digit = c - '0';
    else if (c >= 'a' && c <= 'f')
      digit = c - 'a' + 10;
    else
      break;
    value = value * 16 + static_cast<uint64_t>(digit);
    ++p;
  }
  return value;
}

// The path of the file mapped at `address` from /proc/self/maps, or false. Lines look like
// "7f12a000-7f12b000 rw-s 00000000 fe:01 1234   /data/ar3l.db-shm".
bool FindMappedFile(uint64_t address, char* path, size_t path_size) {
  const int fd = open("/proc/self/maps", O_RDONLY | O_CLOEXEC);
  if (fd < 0) return false;
  char buffer[4096];
  char line[1024];
  size_t line_size = 0;
  bool found = false;
  ssize_t n;
  while (!found && (n = read(fd, buffer, sizeof(buffer))) > 0) {
    for (ssize_t i = 0; i < n && !found; ++i) {
      if (buffer[i] != '\n') {
        if (line_size < sizeof(line) - 1) line[line_size++] = buffer[i];
        continue;
      }
      line[line_size] = '\0';
      line_size = 0;
      const char* p = line;
      const uint64_t start = ParseHex(p);
      if (*p != '-') continue;
      ++p;
      const uint64_t end = ParseHex(p);
      if (address < start || address >= end) continue;
      const char* slash = std::strchr(p, '/');
      if (slash == nullptr) break;  // anonymous memory: not ours to explain
      size_t length = 0;
      while (slash[length] != '\0' && length < path_size - 1) {
        path[length] = slash[length];
        ++length;
      }
      path[length] = '\0';
      found = true;
    }
  }
  close(fd);
  return found;
}

void OnSigbus(int signal_number, siginfo_t* info, void*) {
  char path[512];
  const uint64_t address = reinterpret_cast<uintptr_t>(info->si_addr);
  if (!FindMappedFile(address, path, sizeof(path))) {
    // SA_RESETHAND restored the default action: returning re-runs the faulting access,
    // which now dumps core as an unexplained SIGBUS should.
    return;
  }
  timespec now{};
  clock_gettime(CLOCK_REALTIME, &now);
  Line line;
  line.Add("{\"ts_ms\":");
  line.AddNumber(static_cast<uint64_t>(now.tv_sec) * 1000 +
                 static_cast<uint64_t>(now.tv_nsec) / 1000000);
  line.Add(",\"level\":\"error\",\"component\":\"");
  line.AddQuoted(g_component);
  line.Add("\",\"event\":\"mapped_file_fault\",\"file\":\"");
  line.AddQuoted(path);
  line.Add(
      "\",\"error\":\"SIGBUS touching a memory-mapped file: it can no longer be written "
      "(file system read-only, or the file immutable); exiting with code ");
  line.AddNumber(kMappedFileFaultExitCode);
  line.Add("\"}\n");
  [[maybe_unused]] ssize_t written = write(STDERR_FILENO, line.text, line.size);
  (void)signal_number;
  _exit(kMappedFileFaultExitCode);
}

}  // namespace

void ExitCleanlyOnMappedFileFault(const char* component) {
  g_component = component;
  struct sigaction action {};
  action.sa_sigaction = OnSigbus;
  action.sa_flags = SA_SIGINFO | SA_RESETHAND;
  sigemptyset(&action.sa_mask);
  sigaction(SIGBUS, &action, nullptr);
}

}  // namespace ar3l

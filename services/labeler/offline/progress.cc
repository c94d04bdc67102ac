#include "services/labeler/offline/progress.h"

#include <unistd.h>

#include <cmath>

namespace ar3l::labeler {

std::string FormatDuration(double seconds) {
  const long long total = std::isfinite(seconds) && seconds > 0 ? std::llround(seconds) : 0;
  char text[32];
  std::snprintf(text, sizeof(text), "%lld:%02lld:%02lld", total / 3600, total / 60 % 60,
                total % 60);
  return text;
}

Progress::Progress(std::string title, uint64_t total, bool terminal, std::chrono::seconds interval,
                   std::FILE* out)
    : title_(std::move(title)),
      total_(total),
      terminal_(terminal),
      interval_(interval),
      out_(out),
      start_(Clock::now()),
      last_print_(start_) {}

bool Progress::StderrIsTerminal() { return isatty(STDERR_FILENO) == 1; }

void Progress::Count(bool failed, bool invalid) {
  MutexLock lock(&mutex_);
  ++done_;
  if (failed) ++failed_;
  if (invalid) ++invalid_;
}

void Progress::Note(const std::string& line) {
  MutexLock lock(&mutex_);
  ClearLocked();
  std::fprintf(out_, "%s\n", line.c_str());
  if (terminal_ && !finished_) DrawLocked();
  std::fflush(out_);
}

void Progress::Tick() {
  MutexLock lock(&mutex_);
  if (finished_) return;
  const Clock::time_point now = Clock::now();
  if (terminal_) {
    DrawLocked();
  } else if (interval_.count() > 0 && now - last_print_ >= interval_) {
    std::fprintf(out_, "%s\n", LineLocked(now).c_str());
    last_print_ = now;
  }
  std::fflush(out_);
}

void Progress::Finish() {
  MutexLock lock(&mutex_);
  ClearLocked();
  finished_ = true;
  std::fflush(out_);
}

std::string Progress::Line() const {
  MutexLock lock(&mutex_);
  return LineLocked(Clock::now());
}

double Progress::seconds() const {
  return std::chrono::duration<double>(Clock::now() - start_).count();
}

std::string Progress::LineLocked(Clock::time_point now) const {
  const double elapsed = std::chrono::duration<double>(now - start_).count();
  const double rate = elapsed > 0 ? done_ / elapsed : 0;
  std::string eta = "-:--:--";
  if (done_ >= total_) {
    eta = FormatDuration(0);
  } else if (rate > 0) {
    eta = FormatDuration((total_ - done_) / rate);
  }
  char text[256];
  std::snprintf(text, sizeof(text), "%s %llu/%llu  %.1f/s  ETA %s  failed %llu  invalid %llu",
                title_.c_str(), static_cast<unsigned long long>(done_),
                static_cast<unsigned long long>(total_), rate, eta.c_str(),
                static_cast<unsigned long long>(failed_),
                static_cast<unsigned long long>(invalid_));
  return text;
}

void Progress::DrawLocked() {
  // \r back to the line start, \033[K erases what a longer previous line left behind.
  std::fprintf(out_, "\r%s\033[K", LineLocked(Clock::now()).c_str());
  drawn_ = true;
}

void Progress::ClearLocked() {
  if (!drawn_) return;
  std::fputs("\r\033[K", out_);
  drawn_ = false;
}

}  // namespace ar3l::labeler

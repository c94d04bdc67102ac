// Helpers shared by the fuzz targets of tests/fuzz (see README.md there).
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <algorithm>
#include <cstdlib>
#include <string>
#include <string_view>

// A property the code under test must keep whatever the input: reports and aborts, which
// libFuzzer counts as a crash (and saves the input).
#define FUZZ_CHECK(cond)                                                                  \
  do {                                                                                    \
    if (!(cond)) {                                                                        \
      std::fprintf(stderr, "FUZZ_CHECK failed: %s (%s:%d)\n", #cond, __FILE__, __LINE__); \
      std::abort();                                                                       \
    }                                                                                     \
  } while (0)

namespace ar3l::fuzz {

// Repetition directives, so that a short input can stand for a huge one (a 40,000-character
// key-like message, JSON nested a million levels deep): the byte 0xFE, a count as two bytes
// big-endian, then a unit that runs to the next 0xFF (or the end) stands for the unit repeated
// count times. Everything else is copied as it is. The result is cut at max_bytes.
inline std::string Expand(std::string_view in, size_t max_bytes = size_t(4) << 20) {
  std::string out;
  // Sized first: growing a megabyte string step by step costs more than the code under test.
  size_t total = 0;
  for (size_t i = 0; i < in.size() && total < max_bytes;) {
    if (static_cast<unsigned char>(in[i]) != 0xFE || i + 2 >= in.size()) {
      ++total, ++i;
      continue;
    }
    const size_t count = (size_t(static_cast<unsigned char>(in[i + 1])) << 8) |
                         static_cast<unsigned char>(in[i + 2]);
    size_t end = in.find('\xFF', i + 3);
    if (end == std::string_view::npos) end = in.size();
    total += count * (end - (i + 3));
    i = end + 1;
  }
  out.reserve(std::min(total, max_bytes));
  size_t i = 0;
  while (i < in.size() && out.size() < max_bytes) {
    const unsigned char c = static_cast<unsigned char>(in[i]);
    if (c != 0xFE || i + 2 >= in.size()) {
      out += in[i++];
      continue;
    }
    const size_t count = (size_t(static_cast<unsigned char>(in[i + 1])) << 8) |
                         static_cast<unsigned char>(in[i + 2]);
    size_t end = in.find('\xFF', i + 3);
    if (end == std::string_view::npos) end = in.size();
    const std::string_view unit = in.substr(i + 3, end - (i + 3));
    for (size_t n = 0; n < count && !unit.empty() && out.size() < max_bytes; ++n) out += unit;
    i = end + 1;
  }
  if (out.size() > max_bytes) out.resize(max_bytes);
  return out;
}

inline std::string_view AsText(const uint8_t* data, size_t size) {
  return {reinterpret_cast<const char*>(data), size};
}

// Splits off the first line (without its '\n'); `rest` is what follows it.
inline std::string_view FirstLine(std::string_view text, std::string_view* rest) {
  const size_t nl = text.find('\n');
  if (nl == std::string_view::npos) {
    *rest = {};
    return text;
  }
  *rest = text.substr(nl + 1);
  return text.substr(0, nl);
}

}  // namespace ar3l::fuzz

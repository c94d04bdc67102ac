// A small GIF reader for the benchmarks: every frame of an animated GIF composited onto the
// logical screen, as RGB8. OpenCV 4.6 has no GIF codec and the image's libgif has no headers,
// and the demos in ../shared/datasets/demos are GIFs, so the bench decodes them itself
// (LZW, interlacing, local/global colour tables, transparency, disposal 1-3). Bench-only: the
// product never reads GIFs.
#pragma once

#include <cstdint>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

namespace ar3l::bench {

struct GifFrame {
  int width = 0, height = 0;
  std::vector<uint8_t> rgb;  // [height, width, 3]
};

// Every frame in order; empty with *error set on a malformed file.
inline std::vector<GifFrame> ReadGifFrames(const std::string& path, std::string* error) {
  std::ifstream in(path, std::ios::binary);
  const std::vector<uint8_t> d((std::istreambuf_iterator<char>(in)),
                               std::istreambuf_iterator<char>());
  size_t p = 0;
  auto fail = [&](const std::string& why) {
    *error = path + ": " + why;
    return std::vector<GifFrame>{};
  };
  auto need = [&](size_t n) { return p + n <= d.size(); };
  auto u16 = [&](size_t at) { return int(d[at]) | (int(d[at + 1]) << 8); };
  if (!need(13) || d[0] != 'G' || d[1] != 'I' || d[2] != 'F') return fail("not a GIF");
  const int width = u16(6), height = u16(8);
  const uint8_t screen_flags = d[10];
  const int background = d[11];
  p = 13;
  std::vector<uint8_t> global_table;
  if (screen_flags & 0x80) {
    const size_t n = 3u << ((screen_flags & 7) + 1);
    if (!need(n)) return fail("truncated global colour table");
    global_table.assign(d.begin() + p, d.begin() + p + n);
    p += n;
  }
  std::vector<uint8_t> canvas(size_t(width) * height * 3, 0);
  if (!global_table.empty() && size_t(background) * 3 + 2 < global_table.size()) {
    for (size_t i = 0; i < canvas.size(); i += 3) {
      for (int c = 0; c < 3; ++c) canvas[i + c] = global_table[background * 3 + c];
    }
  }
  const std::vector<uint8_t> background_canvas = canvas;
  int disposal = 0, transparent = -1;
  std::vector<GifFrame> frames;
  auto skip_sub_blocks = [&]() {
    while (need(1) && d[p] != 0) p += 1 + d[p];
    ++p;
  };
  while (need(1)) {
    const uint8_t block = d[p++];
    if (block == 0x3B) break;  // trailer
    if (block == 0x21) {       // extension
      if (!need(1)) return fail("truncated extension");
      const uint8_t label = d[p++];
      if (label == 0xF9 && need(6) && d[p] == 4) {  // graphic control extension
        const uint8_t flags = d[p + 1];
        disposal = (flags >> 2) & 7;
        transparent = (flags & 1) ? d[p + 4] : -1;
      }
      skip_sub_blocks();
      continue;
    }
    if (block != 0x2C) return fail("unknown block " + std::to_string(block));
    if (!need(9)) return fail("truncated image descriptor");
    const int left = u16(p), top = u16(p + 2), w = u16(p + 4), h = u16(p + 6);
    const uint8_t flags = d[p + 8];
    p += 9;
    std::vector<uint8_t> table = global_table;
    if (flags & 0x80) {
      const size_t n = 3u << ((flags & 7) + 1);
      if (!need(n)) return fail("truncated local colour table");
      table.assign(d.begin() + p, d.begin() + p + n);
      p += n;
    }
    if (!need(1)) return fail("truncated image data");
    const int min_code = d[p++];
    if (min_code < 1 || min_code > 11) return fail("bad LZW code size");
    std::vector<uint8_t> data;
    while (need(1) && d[p] != 0) {
      const size_t n = d[p];
      if (!need(n + 1)) return fail("truncated sub-block");
      data.insert(data.end(), d.begin() + p + 1, d.begin() + p + 1 + n);
      p += 1 + n;
    }
    ++p;
    // LZW: prefix/suffix dictionary, codes read LSB first.
    const int clear = 1 << min_code, end_code = clear + 1;
    std::vector<int> prefix(4096, -1);
    std::vector<uint8_t> suffix(4096, 0), stack;
    for (int i = 0; i < clear; ++i) suffix[i] = uint8_t(i);
    std::vector<uint8_t> indices;
    indices.reserve(size_t(w) * h);
    int code_size = min_code + 1, next = clear + 2, previous = -1;
    uint32_t bits = 0;
    int bit_count = 0;
    uint8_t first_of_previous = 0;
    for (size_t byte = 0; byte < data.size() && indices.size() < size_t(w) * h;) {
      while (bit_count < code_size && byte < data.size()) {
        bits |= uint32_t(data[byte++]) << bit_count;
        bit_count += 8;
      }
      if (bit_count < code_size) break;
      const int code = int(bits & ((1u << code_size) - 1));
      bits >>= code_size;
      bit_count -= code_size;
      if (code == clear) {
        code_size = min_code + 1;
        next = clear + 2;
        previous = -1;
        continue;
      }
      if (code == end_code) break;
      int walk = code;
      stack.clear();
      if (previous >= 0 && code >= next) {  // the KwKwK case
        stack.push_back(first_of_previous);
        walk = previous;
      } else if (code >= next) {
        return fail("bad LZW code");
      }
      while (walk >= clear) {
        stack.push_back(suffix[walk]);
        walk = prefix[walk];
      }
      stack.push_back(uint8_t(walk));
      const uint8_t first = stack.back();
      indices.insert(indices.end(), stack.rbegin(), stack.rend());
      if (previous >= 0 && next < 4096) {
        prefix[next] = previous;
        suffix[next] = first;
        ++next;
        if (next == (1 << code_size) && code_size < 12) ++code_size;
      }
      previous = code;
      first_of_previous = first;
    }
    indices.resize(size_t(w) * h, 0);
    // Row order: interlaced images come in four passes.
    std::vector<int> rows;
    if (flags & 0x40) {
      for (auto [start, step] : {std::pair{0, 8}, {4, 8}, {2, 4}, {1, 2}}) {
        for (int y = start; y < h; y += step) rows.push_back(y);
      }
    } else {
      for (int y = 0; y < h; ++y) rows.push_back(y);
    }
    const std::vector<uint8_t> before = canvas;
    for (int r = 0; r < h; ++r) {
      const int y = top + rows[r];
      if (y >= height) continue;
      for (int x = 0; x < w && left + x < width; ++x) {
        const int index = indices[size_t(r) * w + x];
        if (index == transparent || size_t(index) * 3 + 2 >= table.size()) continue;
        uint8_t* out = &canvas[(size_t(y) * width + left + x) * 3];
        for (int c = 0; c < 3; ++c) out[c] = table[index * 3 + c];
      }
    }
    frames.push_back({width, height, canvas});
    if (disposal == 2) {  // restore the frame's rectangle to the background
      for (int y = top; y < top + h && y < height; ++y) {
        for (int x = left; x < left + w && x < width; ++x) {
          for (int c = 0; c < 3; ++c) {
            const size_t i = (size_t(y) * width + x) * 3 + c;
            canvas[i] = background_canvas[i];
          }
        }
      }
    } else if (disposal == 3) {  // restore to what was there before the frame
      canvas = before;
    }
    disposal = 0;
    transparent = -1;
  }
  if (frames.empty()) return fail("no frames");
  return frames;
}

}  // namespace ar3l::bench

// Every frame of an animated GIF composited onto the logical screen, as RGB8, for the
// benchmarks: OpenCV 4.6 has no GIF codec, and the demos in ../shared/datasets/demos are GIFs.
// Decoding (LZW, interlacing, colour tables) is Debian's giflib (libgif-dev); what giflib leaves
// to its callers is composing the frames: transparency and disposal methods 1-3. Bench-only:
// the product never reads GIFs.
#pragma once

#include <gif_lib.h>

#include <algorithm>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace ar3l::bench {

struct GifFrame {
  int width = 0, height = 0;
  std::vector<uint8_t> rgb;  // [height, width, 3]
};

// Every frame in order; empty with *error set on a malformed file.
inline std::vector<GifFrame> ReadGifFrames(const std::string& path, std::string* error) {
  int code = 0;
  auto close = [](GifFileType* gif) { DGifCloseFile(gif, nullptr); };
  std::unique_ptr<GifFileType, decltype(close)> gif(DGifOpenFileName(path.c_str(), &code), close);
  if (gif == nullptr || DGifSlurp(gif.get()) != GIF_OK) {
    *error = path + ": " + GifErrorString(gif == nullptr ? code : gif->Error);
    return {};
  }
  const int width = gif->SWidth, height = gif->SHeight;
  std::vector<uint8_t> canvas(size_t(width) * height * 3, 0);
  const ColorMapObject* global = gif->SColorMap;
  if (global != nullptr && gif->SBackGroundColor < global->ColorCount) {
    const GifColorType& c = global->Colors[gif->SBackGroundColor];
    for (size_t i = 0; i < canvas.size(); i += 3) {
      canvas[i] = c.Red;
      canvas[i + 1] = c.Green;
      canvas[i + 2] = c.Blue;
    }
  }
  const std::vector<uint8_t> background = canvas;
  std::vector<GifFrame> frames;
  for (int f = 0; f < gif->ImageCount; ++f) {
    const SavedImage& image = gif->SavedImages[f];
    GraphicsControlBlock control{DISPOSAL_UNSPECIFIED, false, 0, NO_TRANSPARENT_COLOR};
    DGifSavedExtensionToGCB(gif.get(), f, &control);
    const ColorMapObject* table = image.ImageDesc.ColorMap ? image.ImageDesc.ColorMap : global;
    if (table == nullptr) {
      *error = path + ": frame " + std::to_string(f) + " has no colour table";
      return {};
    }
    const std::vector<uint8_t> before = canvas;
    const GifImageDesc& desc = image.ImageDesc;
    for (int y = 0; y < desc.Height; ++y) {
      for (int x = 0; x < desc.Width; ++x) {
        const int index = image.RasterBits[size_t(y) * desc.Width + x];
        const int cx = desc.Left + x, cy = desc.Top + y;
        if (index == control.TransparentColor || index >= table->ColorCount || cx >= width ||
            cy >= height) {
          continue;
        }
        uint8_t* out = &canvas[(size_t(cy) * width + cx) * 3];
        out[0] = table->Colors[index].Red;
        out[1] = table->Colors[index].Green;
        out[2] = table->Colors[index].Blue;
      }
    }
    frames.push_back({width, height, canvas});
    if (control.DisposalMode == DISPOSE_BACKGROUND) {  // the frame's rectangle to background
      for (int y = desc.Top; y < std::min(height, desc.Top + desc.Height); ++y) {
        for (int x = desc.Left; x < std::min(width, desc.Left + desc.Width); ++x) {
          for (int c = 0; c < 3; ++c) {
            const size_t i = (size_t(y) * width + x) * 3 + c;
            canvas[i] = background[i];
          }
        }
      }
    } else if (control.DisposalMode == DISPOSE_PREVIOUS) {  // back to before the frame
      canvas = before;
    }
  }
  return frames;
}

}  // namespace ar3l::bench

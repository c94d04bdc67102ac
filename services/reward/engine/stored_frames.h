// Frames as storage keeps them, seen through the image module's types.
#pragma once

#include "common/image.h"
#include "storage/types.h"

namespace ar3l::reward {

inline storage::ImageEncoding ToStorage(ImageEncoding encoding) {
  switch (encoding) {
    case ImageEncoding::kJpeg: return storage::ImageEncoding::kJpeg;
    case ImageEncoding::kRawRgb8: return storage::ImageEncoding::kRaw;
    case ImageEncoding::kPng: return storage::ImageEncoding::kPng;
  }
  return storage::ImageEncoding::kPng;
}

inline ImageEncoding FromStorage(storage::ImageEncoding encoding) {
  switch (encoding) {
    case storage::ImageEncoding::kJpeg: return ImageEncoding::kJpeg;
    case storage::ImageEncoding::kRaw: return ImageEncoding::kRawRgb8;
    case storage::ImageEncoding::kPng: return ImageEncoding::kPng;
  }
  return ImageEncoding::kPng;
}

// A view into `frame`'s bytes (which must outlive it).
inline ImageView ViewOf(const storage::Frame& frame) {
  return {FromStorage(frame.encoding), reinterpret_cast<const uint8_t*>(frame.data.data()),
          frame.data.size(), static_cast<uint32_t>(frame.width),
          static_cast<uint32_t>(frame.height)};
}

}  // namespace ar3l::reward

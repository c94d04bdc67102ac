// Frame probing, decoding and preparation (common/image.cc): ProbeImageSize,
// DecodeRgb, PrepareFrame, PrepareFrameRgb, and EncodeRgb of what decoded.
//
// Input: byte 0 = encoding (bits 0-1: 0 raw, 1 png, 2 jpeg, 3 png), bit 2 = for raw frames,
// take the width from byte 1 and the height from the data size, for PNG/JPEG, declare the
// width and height of bytes 1-4; bits 3-4 = output size (84x84, 16x16, 47x47, 13x7); bit 5 =
// re-encode as JPEG (else PNG). Bytes 1-4: width and height, uint16 little-endian. Then the
// image bytes.
#include <cmath>
#include <opencv2/core.hpp>
#include <opencv2/core/utility.hpp>
#include <vector>

#include "common/image.h"
#include "tests/fuzz/fuzz_support.h"

using namespace ar3l;

namespace {

// Smaller than the servers' defaults so that a frame decodes in milliseconds; the checks
// are the same code.
constexpr DecodeLimits kLimits{/*max_side=*/2048, /*max_pixels=*/512 * 512};

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  cv::setNumThreads(0);  // resize and color conversion on this thread: reproducible runs
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 5) return -1;
  const uint8_t flags = data[0];
  static constexpr ImageEncoding kEncodings[] = {ImageEncoding::kRawRgb8, ImageEncoding::kPng,
                                                 ImageEncoding::kJpeg, ImageEncoding::kPng};
  static constexpr int kOut[4][2] = {{84, 84}, {16, 16}, {47, 47}, {13, 7}};
  ImageView view;
  view.encoding = kEncodings[flags & 3];
  const bool given = flags & 4;
  const int out_width = kOut[(flags >> 3) & 3][0], out_height = kOut[(flags >> 3) & 3][1];
  const uint32_t width = data[1] | (data[2] << 8), height = data[3] | (data[4] << 8);
  view.data = data + 5;
  view.size = size - 5;
  if (view.encoding == ImageEncoding::kRawRgb8) {
    if (given) {  // a well-formed raw frame of the data that is there
      view.width = data[1] % 64 + 1;
      view.height = static_cast<uint32_t>(view.size / (3 * view.width));
      view.size = size_t{3} * view.width * view.height;
    } else {
      view.width = width;
      view.height = height;
    }
  } else if (given) {
    view.width = width;
    view.height = height;
  }

  const StatusOr<ImageSize> probed = view.encoding == ImageEncoding::kRawRgb8
                                         ? StatusOr<ImageSize>(InvalidArgumentError("raw"))
                                         : ProbeImageSize(view.data, view.size, view.encoding);

  const StatusOr<cv::Mat> rgb = DecodeRgb(view, kLimits);
  if (rgb.ok()) {
    FUZZ_CHECK(rgb->type() == CV_8UC3 && rgb->isContinuous());
    FUZZ_CHECK(rgb->cols > 0 && rgb->rows > 0);
    FUZZ_CHECK(static_cast<uint32_t>(rgb->cols) <= kLimits.max_side &&
               static_cast<uint32_t>(rgb->rows) <= kLimits.max_side);
    FUZZ_CHECK(uint64_t(rgb->cols) * rgb->rows <= kLimits.max_pixels);
    if (view.encoding != ImageEncoding::kRawRgb8) {
      FUZZ_CHECK(probed.ok());
      FUZZ_CHECK(probed->width == static_cast<uint32_t>(rgb->cols) &&
                 probed->height == static_cast<uint32_t>(rgb->rows));
    }
    if (view.width != 0 || view.height != 0) {
      FUZZ_CHECK(view.width == static_cast<uint32_t>(rgb->cols) &&
                 view.height == static_cast<uint32_t>(rgb->rows));
    }
  }

  // The model's two ways in: same validation, so the same verdict.
  std::vector<float> chw(size_t{3} * out_width * out_height, -1.0f);
  const Status prepared = PrepareFrame(view, kLimits, out_width, out_height, chw.data());
  std::vector<uint8_t> scratch(size_t{3} * out_width * out_height);
  const StatusOr<const uint8_t*> hwc =
      PrepareFrameRgb(view, kLimits, out_width, out_height, scratch.data());
  FUZZ_CHECK(prepared.ok() == rgb.ok());
  FUZZ_CHECK(hwc.ok() == rgb.ok());
  if (!rgb.ok()) {
    FUZZ_CHECK(prepared.code() == rgb.status().code());
    FUZZ_CHECK(hwc.status().code() == rgb.status().code());
    return 0;
  }
  for (float v : chw) FUZZ_CHECK(v >= 0.0f && v <= 1.0f);
  FUZZ_CHECK(*hwc == scratch.data() ||
             (IsRawAtSize(view, out_width, out_height) && *hwc == view.data));
  std::vector<float> from_hwc(chw.size());
  HwcToChwFloat(*hwc, out_width, out_height, from_hwc.data());
  for (float v : from_hwc) FUZZ_CHECK(v >= 0.0f && v <= 1.0f);

  // What the labeler sends a VLM: re-encoded (shrunk to 32), and readable again.
  const ImageEncoding as = (flags & 32) ? ImageEncoding::kJpeg : ImageEncoding::kPng;
  const StatusOr<std::string> encoded = EncodeRgb(*rgb, as, /*jpeg_quality=*/75, /*max_side=*/32);
  FUZZ_CHECK(encoded.ok());
  const auto* bytes = reinterpret_cast<const uint8_t*>(encoded->data());
  const StatusOr<ImageSize> again = ProbeImageSize(bytes, encoded->size(), as);
  FUZZ_CHECK(again.ok());
  FUZZ_CHECK(again->width <= 32 && again->height <= 32);
  FUZZ_CHECK(again->width <= static_cast<uint32_t>(rgb->cols) &&
             again->height <= static_cast<uint32_t>(rgb->rows));
  ImageView round_trip{as, bytes, encoded->size(), 0, 0};
  FUZZ_CHECK(DecodeRgb(round_trip, kLimits).ok());
  return 0;
}

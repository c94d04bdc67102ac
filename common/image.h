// Frame decoding for the policy and the VLM: untrusted bytes (raw RGB8 or PNG/JPEG) in, a
// validated 8-bit RGB cv::Mat or a CHW float tensor in [0,1] out. Every failure is a Status;
// no exception leaves these functions.
#pragma once

#include <cstddef>
#include <cstdint>
#include <opencv2/core.hpp>
#include <string>

#include "common/status.h"

namespace ar3l {

enum class ImageEncoding { kRawRgb8, kPng, kJpeg };

// "raw" / "png" / "jpeg"; "unknown" for a value outside the enum.
const char* ImageEncodingName(ImageEncoding encoding);

// Non-owning view of one frame as it came off the wire. For kRawRgb8, width and height are
// required and data holds height*width*3 bytes, row-major HWC, no padding. For PNG/JPEG they
// are optional (0x0 = not given); if either is non-zero both must match the encoded size.
struct ImageView {
  ImageEncoding encoding = ImageEncoding::kRawRgb8;
  const uint8_t* data = nullptr;
  size_t size = 0;
  uint32_t width = 0;
  uint32_t height = 0;
};

// Enforced before any pixel memory is allocated (for PNG/JPEG from the header alone), so a
// small file cannot make us allocate gigabytes.
struct DecodeLimits {
  uint32_t max_side = 16384;
  uint64_t max_pixels = 4096ull * 4096ull;
};

struct ImageSize {
  uint32_t width = 0;
  uint32_t height = 0;
};

// Reads width and height from the PNG IHDR or the JPEG SOFn header without decoding. Checks
// the signature (and the IHDR CRC) but not the limits. Raw frames have no header: error.
StatusOr<ImageSize> ProbeImageSize(const uint8_t* data, size_t size, ImageEncoding encoding);

// Validates `image` against `limits` and returns it as CV_8UC3 in RGB order, continuous and
// owning its memory. Gray is replicated, alpha dropped (not composited), 16-bit scaled to 8
// (rounded v * 255 / 65535); PNG tRNS and gAMA are ignored: the samples as stored. JPEG EXIF
// orientation is not applied; CMYK/YCCK JPEGs are converted naively (no color profile). PNG and
// JPEG errors end up in the Status; libpng and libjpeg print nothing to stderr. libjpeg's
// warnings about damaged data do not fail the decode: it finishes the image (a scan cut short
// ends in gray), as cv::imdecode did.
StatusOr<cv::Mat> DecodeRgb(const ImageView& image, const DecodeLimits& limits);

// Resizes a CV_8UC3 RGB image to out_width x out_height (INTER_AREA, INTER_LINEAR when
// enlarging both sides; skipped at equal size) and writes 3*out_height*out_width floats to
// dst as planes R, G, B, each row-major, values v * (1/255.f).
Status RgbToChwFloat(const cv::Mat& rgb, int out_width, int out_height, float* dst);

// DecodeRgb + RgbToChwFloat. Raw frames are read in place (no copy before the resize, no
// resize at all at the model size). dst is left untouched on error.
Status PrepareFrame(const ImageView& image, const DecodeLimits& limits, int out_width,
                    int out_height, float* dst);

// The frame as HWC RGB8 at out_width x out_height, left as bytes so that a batch of frames can
// be converted to floats later in one place (HwcToChwFloat). A raw frame already at that size
// is not copied: the result points into image.data (IsRawAtSize). Any other frame is decoded
// and resized into `scratch` (out_height*out_width*3 bytes, may be null only when
// IsRawAtSize). Same validation and errors as PrepareFrame; scratch is untouched on error.
bool IsRawAtSize(const ImageView& image, int width, int height);
StatusOr<const uint8_t*> PrepareFrameRgb(const ImageView& image, const DecodeLimits& limits,
                                         int out_width, int out_height, uint8_t* scratch);

// HWC uint8 (width*height*3 bytes, no padding) -> 3*height*width floats, planes R, G, B, values
// v * (1/255.f): exactly what RgbToChwFloat writes at equal size.
void HwcToChwFloat(const uint8_t* hwc, int width, int height, float* dst);

// PNG or JPEG bytes of a CV_8UC3 RGB image, for storage and for the VLM. If max_side > 0 and
// the longer side exceeds it, the image is first shrunk (INTER_AREA, aspect kept, longer side
// == max_side); it is never enlarged. jpeg_quality is 1..100 and ignored for PNG.
StatusOr<std::string> EncodeRgb(const cv::Mat& rgb, ImageEncoding encoding, int jpeg_quality = 90,
                                uint32_t max_side = 0);

}  // namespace ar3l

#include "common/image.h"

#include <png.h>
#include <zlib.h>

#include <algorithm>
#include <climits>
#include <cmath>
#include <csetjmp>
#include <cstdio>
#include <cstring>
#include <exception>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

// jpeglib.h uses FILE and size_t without declaring them: after <cstdio>.
#include <jpeglib.h>

namespace ar3l {
namespace {

// The wire format is untrusted: everything below reads bytes only after a bounds check.

constexpr uint8_t kPngSignature[8] = {0x89, 'P', 'N', 'G', 0x0D, 0x0A, 0x1A, 0x0A};
// Signature, IHDR length + type, 13 data bytes, CRC.
constexpr size_t kPngHeaderBytes = 8 + 4 + 4 + 13 + 4;

uint16_t ReadBe16(const uint8_t* p) { return static_cast<uint16_t>((p[0] << 8) | p[1]); }

uint32_t ReadBe32(const uint8_t* p) {
  return (uint32_t{p[0]} << 24) | (uint32_t{p[1]} << 16) | (uint32_t{p[2]} << 8) | p[3];
}

bool LooksLikePng(const uint8_t* data, size_t size) {
  return size >= sizeof(kPngSignature) && std::memcmp(data, kPngSignature, 8) == 0;
}

bool LooksLikeJpeg(const uint8_t* data, size_t size) {
  return size >= 3 && data[0] == 0xFF && data[1] == 0xD8 && data[2] == 0xFF;
}

// Helps the caller who mislabelled the encoding.
std::string SniffHint(const uint8_t* data, size_t size) {
  if (LooksLikePng(data, size)) return " (data looks like png)";
  if (LooksLikeJpeg(data, size)) return " (data looks like jpeg)";
  return "";
}

// Message prefix naming the input kind.
const char* What(ImageEncoding encoding) {
  return encoding == ImageEncoding::kRawRgb8 ? "raw frame" : ImageEncodingName(encoding);
}

std::string Dims(uint64_t width, uint64_t height) {
  return std::to_string(width) + "x" + std::to_string(height);
}

std::string Hex(unsigned value) {
  static constexpr char kDigits[] = "0123456789ABCDEF";
  return std::string("0x") + kDigits[(value >> 4) & 0xF] + kDigits[value & 0xF];
}

StatusOr<ImageSize> ProbePng(const uint8_t* data, size_t size) {
  if (!LooksLikePng(data, size)) {
    return InvalidArgumentError("png: bad signature" + SniffHint(data, size));
  }
  if (size < kPngHeaderBytes) {
    return InvalidArgumentError("png: " + std::to_string(size) +
                                " bytes, too short for the IHDR chunk (need at least " +
                                std::to_string(kPngHeaderBytes) + ")");
  }
  if (ReadBe32(data + 8) != 13 || std::memcmp(data + 12, "IHDR", 4) != 0) {
    return InvalidArgumentError("png: first chunk is not a 13-byte IHDR");
  }
  if (crc32(0L, data + 12, 4 + 13) != ReadBe32(data + 29)) {  // zlib: the PNG CRC-32
    return InvalidArgumentError("png: IHDR CRC mismatch, corrupt header");
  }
  return ImageSize{ReadBe32(data + 16), ReadBe32(data + 20)};
}

// SOF0..SOF15 minus the markers sharing that range: DHT (C4), JPG (C8), DAC (CC).
bool IsSof(uint8_t marker) {
  return marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC;
}

StatusOr<ImageSize> ProbeJpeg(const uint8_t* data, size_t size) {
  if (size < 2 || data[0] != 0xFF || data[1] != 0xD8) {
    return InvalidArgumentError("jpeg: missing SOI marker" + SniffHint(data, size));
  }
  const std::string no_sof =
      "jpeg: no SOF marker in " + std::to_string(size) + " bytes, truncated or not a jpeg";
  size_t pos = 2;
  while (true) {
    if (pos >= size) return InvalidArgumentError(no_sof);
    if (data[pos] != 0xFF) {
      return InvalidArgumentError("jpeg: expected a marker at offset " + std::to_string(pos) +
                                  ", found " + Hex(data[pos]));
    }
    while (pos < size && data[pos] == 0xFF) ++pos;  // Fill bytes may precede any marker.
    if (pos >= size) return InvalidArgumentError(no_sof);
    const size_t marker_offset = pos - 1;
    const uint8_t marker = data[pos++];
    // TEM and RSTn stand alone; every other marker before the SOF carries a length.
    if (marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) continue;
    if (marker == 0x00 || marker == 0xD8 || marker == 0xD9 || marker == 0xDA) {
      return InvalidArgumentError("jpeg: marker " + Hex(marker) + " at offset " +
                                  std::to_string(marker_offset) + " before any SOF marker");
    }
    if (size - pos < 2 || ReadBe16(data + pos) < 2 || ReadBe16(data + pos) > size - pos) {
      return InvalidArgumentError("jpeg: segment " + Hex(marker) + " at offset " +
                                  std::to_string(marker_offset) + " is truncated or malformed");
    }
    const uint16_t length = ReadBe16(data + pos);
    if (IsSof(marker)) {
      // Length(2) precision(1) height(2) width(2) components(1).
      if (length < 8) return InvalidArgumentError("jpeg: SOF segment too short");
      const uint16_t height = ReadBe16(data + pos + 3);
      const uint16_t width = ReadBe16(data + pos + 5);
      // Height 0 defers it to a DNL marker, which libjpeg cannot decode either.
      if (height == 0) return InvalidArgumentError("jpeg: SOF height 0 (DNL) is not supported");
      return ImageSize{width, height};
    }
    pos += length;
  }
}

Status CheckDims(ImageEncoding encoding, uint32_t width, uint32_t height,
                 const DecodeLimits& limits) {
  const char* what = What(encoding);
  if (width == 0 || height == 0) {
    return InvalidArgumentError(std::string(what) + ": zero dimension " + Dims(width, height));
  }
  // cv::Mat sizes are int, whatever the configured limit.
  const uint32_t max_side = std::min<uint32_t>(limits.max_side, INT_MAX);
  if (width > max_side || height > max_side) {
    return InvalidArgumentError(std::string(what) + ": " + Dims(width, height) +
                                " exceeds the max side of " + std::to_string(max_side));
  }
  const uint64_t pixels = uint64_t{width} * height;
  if (pixels > limits.max_pixels) {
    return InvalidArgumentError(std::string(what) + ": " + Dims(width, height) + " = " +
                                std::to_string(pixels) + " pixels exceeds the limit of " +
                                std::to_string(limits.max_pixels) + " pixels");
  }
  return Status::Ok();
}

Status CheckData(const ImageView& image) {
  if (image.size == 0) {
    return InvalidArgumentError(std::string(What(image.encoding)) + ": empty data");
  }
  if (image.data == nullptr) {
    return InvalidArgumentError(std::string(What(image.encoding)) + ": null data pointer with " +
                                std::to_string(image.size) + " bytes");
  }
  return Status::Ok();
}

Status ValidateRaw(const ImageView& image, const DecodeLimits& limits) {
  AR3L_RETURN_IF_ERROR(CheckData(image));
  AR3L_RETURN_IF_ERROR(CheckDims(image.encoding, image.width, image.height, limits));
  // Cannot overflow: both sides are <= INT_MAX after CheckDims.
  const uint64_t expected = uint64_t{image.width} * image.height * 3;
  if (image.size != expected) {
    return InvalidArgumentError("raw frame: " + std::to_string(image.size) + " bytes, expected " +
                                std::to_string(expected) + " for " +
                                Dims(image.width, image.height) + "x3");
  }
  return Status::Ok();
}

// Non-owning header over a validated raw frame; nothing is written through it.
cv::Mat WrapRaw(const ImageView& image) {
  return cv::Mat(static_cast<int>(image.height), static_cast<int>(image.width), CV_8UC3,
                 const_cast<uint8_t*>(image.data));
}

// The frame's RGB8 pixels: a raw frame validated and read in place (the Mat does not own
// them), anything else decoded.
StatusOr<cv::Mat> ViewOrDecode(const ImageView& image, const DecodeLimits& limits) {
  if (image.encoding != ImageEncoding::kRawRgb8) return DecodeRgb(image, limits);
  AR3L_RETURN_IF_ERROR(ValidateRaw(image, limits));
  return WrapRaw(image);
}

// libjpeg only warns on a truncated stream and returns gray-filled rows, so a missing EOI is
// the one cheap sign of truncation we get. Trailing zero padding is tolerated.
Status CheckJpegEnd(const uint8_t* data, size_t size) {
  size_t end = size;
  while (end > 0 && data[end - 1] == 0x00) --end;
  if (end < 4 || data[end - 2] != 0xFF || data[end - 1] != 0xD9) {
    return InvalidArgumentError("jpeg: no EOI marker at the end of " + std::to_string(size) +
                                " bytes, data truncated");
  }
  return Status::Ok();
}

// ---- PNG: libpng directly ---------------------------------------------------------------------
//
// OpenCV's PNG codec leaves libpng's default handlers in place, which print "libpng error: ..."
// to stderr, outside the JSON log (issue item 14). Here libpng's messages go into the Status.
// libpng's simplified API (png_image_*) is quiet too, but it converts to sRGB: it applies gAMA,
// takes 16-bit samples as linear and composites alpha, which changed 82 of 104 layouts tested
// against the former cv::imdecode output. The transforms below give that output byte for byte
// (tests/common/image_test.cc compares every layout, every 16-bit value and mutated files).

struct PngSource {
  const uint8_t* data = nullptr;
  size_t size = 0;
  size_t offset = 0;
  char error[160] = "";  // libpng's message for the error that stopped the decode
};

// libpng calls these from C: nothing may throw, and PngError must not return.
[[noreturn]] void PngError(png_structp png, png_const_charp message) {
  auto* source = static_cast<PngSource*>(png_get_error_ptr(png));
  std::snprintf(source->error, sizeof(source->error), "%s", message);
  png_longjmp(png, 1);
}

// Warnings are about data libpng skips and decodes without (an ancillary chunk with a bad CRC,
// an unknown sRGB profile): what OpenCV decoded too.
void PngWarning(png_structp, png_const_charp) {}

void PngRead(png_structp png, png_bytep out, size_t length) {
  auto* source = static_cast<PngSource*>(png_get_io_ptr(png));
  if (length > source->size - source->offset) png_error(png, "unexpected end of data");
  std::memcpy(out, source->data + source->offset, length);
  source->offset += length;
}

// Decodes source's PNG into `rows` (height pointers to width * 3 bytes) as RGB8: palette
// expanded, gray replicated (1/2/4-bit scaled to 8), alpha and tRNS dropped, gAMA ignored,
// 16-bit rounded to v * 255 / 65535 (what cv::imdecode + convertTo(1/257) gave). False with
// source->error set on failure. libpng errors longjmp back to the setjmp here, so no object
// with a destructor may live in this frame.
bool ReadPngRgb8(PngSource* source, png_structp png, png_infop info, uint32_t width,
                 uint32_t height, png_bytep* rows) {
  if (setjmp(png_jmpbuf(png)) != 0) return false;
  png_set_read_fn(png, source, PngRead);
  png_read_info(png, info);
  png_uint_32 png_width = 0;
  png_uint_32 png_height = 0;
  int bit_depth = 0;
  int color_type = 0;
  png_get_IHDR(png, info, &png_width, &png_height, &bit_depth, &color_type, nullptr, nullptr,
               nullptr);
  if (png_width != width || png_height != height) {
    png_error(png, "IHDR size differs from the probed one");  // cannot happen: same bytes
  }
  if (color_type == PNG_COLOR_TYPE_PALETTE) png_set_palette_to_rgb(png);
  if ((color_type & PNG_COLOR_MASK_COLOR) == 0) {
    if (bit_depth < 8) png_set_expand_gray_1_2_4_to_8(png);
    png_set_gray_to_rgb(png);
  }
  png_set_strip_alpha(png);  // also cancels the tRNS expansion png_set_palette_to_rgb asks for
  png_set_scale_16(png);
  png_set_interlace_handling(png);
  png_read_update_info(png, info);
  if (png_get_rowbytes(png, info) != size_t{width} * 3) {
    png_error(png, "unexpected row layout after the RGB8 transforms");  // guards `rows`
  }
  png_read_image(png, rows);
  png_read_end(png, nullptr);  // the chunks after the image data must be sound too
  return true;
}

StatusOr<cv::Mat> DecodePng(const ImageView& image, const ImageSize& size) {
  cv::Mat rgb;
  std::vector<png_bytep> rows;
  try {
    rgb.create(static_cast<int>(size.height), static_cast<int>(size.width), CV_8UC3);
    rows.resize(size.height);
  } catch (const std::exception& e) {
    return InternalError(std::string("png: cannot allocate ") + Dims(size.width, size.height) +
                         ": " + e.what());
  }
  for (uint32_t y = 0; y < size.height; ++y) rows[y] = rgb.ptr<uint8_t>(static_cast<int>(y));
  PngSource source;
  source.data = image.data;
  source.size = image.size;
  png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, &source, PngError, PngWarning);
  if (png == nullptr) return InternalError("png: cannot create a libpng decoder");
  png_infop info = png_create_info_struct(png);
  if (info == nullptr) {
    png_destroy_read_struct(&png, nullptr, nullptr);
    return InternalError("png: cannot create a libpng decoder");
  }
  const bool ok = ReadPngRgb8(&source, png, info, size.width, size.height, rows.data());
  png_destroy_read_struct(&png, &info, nullptr);
  if (!ok) {
    return InvalidArgumentError("png: decode failed, corrupt or truncated data (" +
                                std::to_string(image.size) + " bytes): " + source.error);
  }
  return rgb;
}

// ---- JPEG: libjpeg directly --------------------------------------------------------------------
//
// OpenCV's JPEG codec keeps libjpeg's default emit_message, which prints the first warning of
// each decode to stderr ("Corrupt JPEG data: premature end of data segment", "... bad Huffman
// code", "... N extraneous bytes before marker 0xd9"), outside the JSON log (issue item 14).
// Here libjpeg's error manager says nothing: an error longjmps back with libjpeg's message for
// the Status, and warnings are dropped.
//
// Warnings do not fail the decode. Each is libjpeg recovering from damaged data and going on: a
// scan that ends early (premature end of data segment) is finished with zero coefficients, so
// the rest of the image is flat gray; a bad Huffman code is read as a zero; a restart marker out
// of sequence is resynchronised; stray bytes before a marker are skipped. cv::imdecode returned
// those images and the frames were used; failing them now would change which frames are
// accepted. Truncation without an EOI stays refused (CheckJpegEnd).
//
// Everything else is what OpenCV 4.6's decoder did under cv::imdecode(IMREAD_UNCHANGED), so the
// pixels are the same bytes (tests/common/image_test.cc compares 255 layouts at 3 sizes, damaged
// files and the dataset's frames re-encoded as JPEG):
// * libjpeg's defaults: islow IDCT, fancy upsampling, block smoothing of progressive scans;
// * color written as RGB by libjpeg (OpenCV had the same samples in BGR order, which the caller
//   swapped back), gray replicated to RGB by libjpeg (the copy GRAY2RGB made), and 4-component
//   files (CMYK, YCCK) read as CMYK and converted with OpenCV's arithmetic;
// * no EXIF orientation: imdecode applies it only without IMREAD_UNCHANGED;
// * a source that suspends at the end of the data, as OpenCV's did, where jpeg_mem_src would
//   invent an EOI and accept files that were refused: data ending inside a marker segment fails;
// * an error after the last row (jpeg_finish_decompress reading the markers after the scan)
//   keeps the image: OpenCV had marked the decode successful before that call.
// One outcome differs: data that ends inside the scan although it ends with FF D9 (a truncated
// SOS header takes the FF) makes jpeg_read_scanlines return no row. OpenCV ignored that and
// returned its row buffer, never written (uninitialised memory); here the decode fails.

struct JpegErrors {
  jpeg_error_mgr pub;  // first member: libjpeg hands back a pointer to it
  std::jmp_buf jump;
  bool rows_done = false;              // every row decoded: a later error keeps the image
  char message[JMSG_LENGTH_MAX] = "";  // libjpeg's message for the error that stopped the decode
};

// libjpeg calls these from C: nothing may throw, and JpegErrorExit must not return.
[[noreturn]] void JpegErrorExit(j_common_ptr cinfo) {
  auto* errors = reinterpret_cast<JpegErrors*>(cinfo->err);
  (*cinfo->err->format_message)(cinfo, errors->message);
  std::longjmp(errors->jump, 1);
}

// Warnings (level -1) are counted as libjpeg's default does; nothing is printed.
void JpegEmitMessage(j_common_ptr cinfo, int msg_level) {
  if (msg_level < 0) ++cinfo->err->num_warnings;
}

void JpegOutputMessage(j_common_ptr) {}

void JpegSourceNoop(j_decompress_ptr) {}

// The whole frame is in memory, there is never more: FALSE suspends the decoder.
boolean JpegFillInput(j_decompress_ptr) { return FALSE; }

void JpegSkipInput(j_decompress_ptr cinfo, long count) {
  jpeg_source_mgr* source = cinfo->src;
  if (count <= 0) return;
  const size_t n = std::min(static_cast<size_t>(count), source->bytes_in_buffer);
  source->next_input_byte += n;
  source->bytes_in_buffer -= n;
}

// Adobe CMYK (as libjpeg returns it, inverted) to RGB: channel = k - (255 - channel) * k / 256,
// the arithmetic of OpenCV's icvCvt_CMYK2BGR_8u_C4C3R.
void CmykRowToRgb(const uint8_t* cmyk, uint32_t width, uint8_t* rgb) {
  for (uint32_t x = 0; x < width; ++x, cmyk += 4, rgb += 3) {
    const int k = cmyk[3];
    for (int c = 0; c < 3; ++c) rgb[c] = static_cast<uint8_t>(k - (((255 - cmyk[c]) * k) >> 8));
  }
}

enum class JpegRead { kOk, kError, kSuspended };

// Decodes the JPEG `source` points at into `pixels` (height rows of width * 3 bytes) as RGB8.
// kError with errors->message set on failure, kSuspended when the data ends early (inside a
// marker segment, or inside the scan). libjpeg errors longjmp back to the setjmp here, so no
// object with a destructor may live in this frame.
JpegRead ReadJpegRgb8(jpeg_decompress_struct* cinfo, JpegErrors* errors, jpeg_source_mgr* source,
                      uint32_t width, uint32_t height, uint8_t* pixels) {
  if (setjmp(errors->jump) != 0) return errors->rows_done ? JpegRead::kOk : JpegRead::kError;
  jpeg_create_decompress(cinfo);
  cinfo->src = source;
  if (jpeg_read_header(cinfo, TRUE) != JPEG_HEADER_OK) return JpegRead::kSuspended;
  if (cinfo->image_width != width || cinfo->image_height != height) {
    std::snprintf(errors->message, sizeof(errors->message), "%s",
                  "SOF size differs from the probed one");  // cannot happen: same bytes
    return JpegRead::kError;
  }
  const bool cmyk = cinfo->num_components == 4;
  cinfo->out_color_space = cmyk ? JCS_CMYK : JCS_EXT_RGB;
  if (!jpeg_start_decompress(cinfo)) return JpegRead::kSuspended;  // in a multi-scan file
  if (cinfo->output_width != width || cinfo->output_height != height ||
      cinfo->output_components != (cmyk ? 4 : 3)) {
    std::snprintf(errors->message, sizeof(errors->message), "%s",
                  "unexpected output layout");  // guards `pixels`
    return JpegRead::kError;
  }
  const size_t row_bytes = size_t{width} * 3;
  if (cmyk) {
    JSAMPARRAY buffer = (*cinfo->mem->alloc_sarray)(reinterpret_cast<j_common_ptr>(cinfo),
                                                    JPOOL_IMAGE, width * 4, 1);
    while (cinfo->output_scanline < height) {
      uint8_t* row = pixels + cinfo->output_scanline * row_bytes;
      if (jpeg_read_scanlines(cinfo, buffer, 1) != 1) return JpegRead::kSuspended;
      CmykRowToRgb(buffer[0], width, row);
    }
  } else {
    constexpr uint32_t kBatch = 16;  // rows offered per call; libjpeg fills one row group's
    while (cinfo->output_scanline < height) {
      JSAMPROW rows[kBatch];
      const uint32_t n = std::min(kBatch, height - cinfo->output_scanline);
      for (uint32_t i = 0; i < n; ++i) rows[i] = pixels + (cinfo->output_scanline + i) * row_bytes;
      if (jpeg_read_scanlines(cinfo, rows, n) == 0) return JpegRead::kSuspended;
    }
  }
  errors->rows_done = true;
  jpeg_finish_decompress(cinfo);  // suspension here keeps the image too
  return JpegRead::kOk;
}

StatusOr<cv::Mat> DecodeJpeg(const ImageView& image, const ImageSize& size) {
  AR3L_RETURN_IF_ERROR(CheckJpegEnd(image.data, image.size));
  cv::Mat rgb;
  try {
    rgb.create(static_cast<int>(size.height), static_cast<int>(size.width), CV_8UC3);
  } catch (const std::exception& e) {
    return InternalError(std::string("jpeg: cannot allocate ") + Dims(size.width, size.height) +
                         ": " + e.what());
  }
  JpegErrors errors;
  jpeg_decompress_struct cinfo{};  // zeroed: jpeg_destroy_decompress is safe whatever failed
  cinfo.err = jpeg_std_error(&errors.pub);
  errors.pub.error_exit = JpegErrorExit;
  errors.pub.emit_message = JpegEmitMessage;
  errors.pub.output_message = JpegOutputMessage;
  jpeg_source_mgr source{};
  source.next_input_byte = image.data;
  source.bytes_in_buffer = image.size;
  source.init_source = JpegSourceNoop;
  source.fill_input_buffer = JpegFillInput;
  source.skip_input_data = JpegSkipInput;
  source.resync_to_restart = jpeg_resync_to_restart;
  source.term_source = JpegSourceNoop;
  const JpegRead read =
      ReadJpegRgb8(&cinfo, &errors, &source, size.width, size.height, rgb.ptr<uint8_t>());
  jpeg_destroy_decompress(&cinfo);
  if (read != JpegRead::kOk) {
    return InvalidArgumentError(
        "jpeg: decode failed, corrupt or truncated data (" + std::to_string(image.size) +
        " bytes): " + (read == JpegRead::kSuspended ? "unexpected end of data" : errors.message));
  }
  return rgb;
}

StatusOr<cv::Mat> DecodeEncoded(const ImageView& image, const DecodeLimits& limits) {
  const char* what = What(image.encoding);
  AR3L_RETURN_IF_ERROR(CheckData(image));
  if (image.size > static_cast<size_t>(INT_MAX)) {
    return InvalidArgumentError(std::string(what) + ": " + std::to_string(image.size) +
                                " bytes, more than the decoder accepts");
  }
  StatusOr<ImageSize> header = ProbeImageSize(image.data, image.size, image.encoding);
  if (!header.ok()) return header.status();
  // Limits come from the header alone so a bomb is refused before the decoder allocates.
  AR3L_RETURN_IF_ERROR(CheckDims(image.encoding, header->width, header->height, limits));
  if ((image.width != 0 || image.height != 0) &&
      (image.width != header->width || image.height != header->height)) {
    return InvalidArgumentError(std::string(what) + ": request says " +
                                Dims(image.width, image.height) + " but the image is " +
                                Dims(header->width, header->height));
  }
  if (image.encoding == ImageEncoding::kPng) return DecodePng(image, *header);
  return DecodeJpeg(image, *header);
}

// Area averaging avoids aliasing when shrinking; it brings nothing when enlarging.
int ChooseInterpolation(const cv::Size& from, const cv::Size& to) {
  return (to.width >= from.width && to.height >= from.height) ? cv::INTER_LINEAR : cv::INTER_AREA;
}

// The one pass over the output: `width` HWC uint8 pixels -> three float planes. x86-64's
// baseline (SSE2) has no byte shuffles, so GCC's AVX2 clone of this loop is ~4x faster (7.9
// -> 2.1 us per 84x84 frame here); the values are the same, one exact multiply per pixel.
#if defined(__GNUC__) && defined(__x86_64__) && !defined(__clang__)
__attribute__((target_clones("avx2", "default")))
#endif
void DeinterleaveRow(const uint8_t* p, size_t width, float* r, float* g, float* b) {
  constexpr float kScale = 1.0f / 255.0f;
  for (size_t x = 0; x < width; ++x) {
    r[x] = p[3 * x] * kScale;
    g[x] = p[3 * x + 1] * kScale;
    b[x] = p[3 * x + 2] * kScale;
  }
}

void DeinterleaveToChw(const cv::Mat& rgb, float* dst) {
  const size_t width = static_cast<size_t>(rgb.cols);
  const size_t plane = width * static_cast<size_t>(rgb.rows);
  for (int y = 0; y < rgb.rows; ++y) {
    const size_t row = static_cast<size_t>(y) * width;
    // Per row: the input may be an ROI.
    DeinterleaveRow(rgb.ptr<uint8_t>(y), width, dst + row, dst + plane + row,
                    dst + 2 * plane + row);
  }
}

}  // namespace

const char* ImageEncodingName(ImageEncoding encoding) {
  switch (encoding) {
    case ImageEncoding::kRawRgb8: return "raw";
    case ImageEncoding::kPng: return "png";
    case ImageEncoding::kJpeg: return "jpeg";
  }
  return "unknown";
}

StatusOr<ImageSize> ProbeImageSize(const uint8_t* data, size_t size, ImageEncoding encoding) {
  if (data == nullptr && size != 0) return InvalidArgumentError("probe: null data pointer");
  if (data == nullptr) size = 0;
  switch (encoding) {
    case ImageEncoding::kPng: return ProbePng(data, size);
    case ImageEncoding::kJpeg: return ProbeJpeg(data, size);
    case ImageEncoding::kRawRgb8:
      return InvalidArgumentError("raw frame: no header to probe, width and height must be given");
  }
  return InvalidArgumentError("unknown image encoding " +
                              std::to_string(static_cast<int>(encoding)));
}

StatusOr<cv::Mat> DecodeRgb(const ImageView& image, const DecodeLimits& limits) {
  switch (image.encoding) {
    case ImageEncoding::kRawRgb8: {
      AR3L_RETURN_IF_ERROR(ValidateRaw(image, limits));
      try {
        return WrapRaw(image).clone();  // The caller's buffer may not outlive the Mat.
      } catch (const std::exception& e) {
        return InternalError(std::string("raw frame: copy failed: ") + e.what());
      }
    }
    case ImageEncoding::kPng:
    case ImageEncoding::kJpeg: return DecodeEncoded(image, limits);
  }
  return InvalidArgumentError("unknown image encoding " +
                              std::to_string(static_cast<int>(image.encoding)));
}

Status RgbToChwFloat(const cv::Mat& rgb, int out_width, int out_height, float* dst) {
  if (rgb.empty() || rgb.type() != CV_8UC3) {
    return InvalidArgumentError("rgb to chw: expected a non-empty 8UC3 image, got " +
                                cv::typeToString(rgb.type()) + " " + Dims(rgb.cols, rgb.rows));
  }
  if (out_width <= 0 || out_height <= 0) {
    return InvalidArgumentError("rgb to chw: output size " + std::to_string(out_width) + "x" +
                                std::to_string(out_height) + " must be positive");
  }
  if (dst == nullptr) return InvalidArgumentError("rgb to chw: null output buffer");
  const cv::Size out(out_width, out_height);
  if (rgb.size() == out) {
    DeinterleaveToChw(rgb, dst);
    return Status::Ok();
  }
  try {
    // Reused across calls: at a fixed model size the resize allocates once per thread.
    thread_local cv::Mat resized;
    cv::resize(rgb, resized, out, 0, 0, ChooseInterpolation(rgb.size(), out));
    DeinterleaveToChw(resized, dst);
  } catch (const std::exception& e) {
    return InternalError(std::string("rgb to chw: resize failed: ") + e.what());
  }
  return Status::Ok();
}

Status PrepareFrame(const ImageView& image, const DecodeLimits& limits, int out_width,
                    int out_height, float* dst) {
  StatusOr<cv::Mat> rgb = ViewOrDecode(image, limits);
  if (!rgb.ok()) return rgb.status();
  return RgbToChwFloat(*rgb, out_width, out_height, dst);
}

bool IsRawAtSize(const ImageView& image, int width, int height) {
  return image.encoding == ImageEncoding::kRawRgb8 && width > 0 && height > 0 &&
         image.width == static_cast<uint32_t>(width) &&
         image.height == static_cast<uint32_t>(height);
}

StatusOr<const uint8_t*> PrepareFrameRgb(const ImageView& image, const DecodeLimits& limits,
                                         int out_width, int out_height, uint8_t* scratch) {
  if (out_width <= 0 || out_height <= 0) {
    return InvalidArgumentError("rgb frame: output size " + std::to_string(out_width) + "x" +
                                std::to_string(out_height) + " must be positive");
  }
  StatusOr<cv::Mat> decoded = ViewOrDecode(image, limits);
  if (!decoded.ok()) return decoded.status();
  if (IsRawAtSize(image, out_width, out_height)) return image.data;
  if (scratch == nullptr) return InvalidArgumentError("rgb frame: null scratch buffer");
  const cv::Mat& rgb = *decoded;
  const cv::Size out(out_width, out_height);
  cv::Mat dst(out, CV_8UC3, scratch);  // resize writes here: same size and type
  try {
    if (rgb.size() == out) {
      rgb.copyTo(dst);
    } else {
      cv::resize(rgb, dst, out, 0, 0, ChooseInterpolation(rgb.size(), out));
    }
  } catch (const std::exception& e) {
    return InternalError(std::string("rgb frame: resize failed: ") + e.what());
  }
  if (dst.data != scratch) return InternalError("rgb frame: resize reallocated its output");
  return static_cast<const uint8_t*>(scratch);
}

void HwcToChwFloat(const uint8_t* hwc, int width, int height, float* dst) {
  // No padding anywhere: the whole frame is one row.
  const size_t plane = static_cast<size_t>(width) * static_cast<size_t>(height);
  DeinterleaveRow(hwc, plane, dst, dst + plane, dst + 2 * plane);
}

StatusOr<std::string> EncodeRgb(const cv::Mat& rgb, ImageEncoding encoding, int jpeg_quality,
                                uint32_t max_side) {
  if (rgb.empty() || rgb.type() != CV_8UC3) {
    return InvalidArgumentError("encode: expected a non-empty 8UC3 image, got " +
                                cv::typeToString(rgb.type()) + " " + Dims(rgb.cols, rgb.rows));
  }
  std::vector<int> params;
  const char* extension = nullptr;
  switch (encoding) {
    case ImageEncoding::kPng: extension = ".png"; break;
    case ImageEncoding::kJpeg:
      if (jpeg_quality < 1 || jpeg_quality > 100) {
        return InvalidArgumentError("encode: jpeg quality " + std::to_string(jpeg_quality) +
                                    " is outside 1..100");
      }
      extension = ".jpg";
      params = {cv::IMWRITE_JPEG_QUALITY, jpeg_quality};
      break;
    case ImageEncoding::kRawRgb8:
      return InvalidArgumentError("encode: raw is not an encoded format, use png or jpeg");
  }
  if (extension == nullptr) {
    return InvalidArgumentError("encode: unknown image encoding " +
                                std::to_string(static_cast<int>(encoding)));
  }
  try {
    cv::Mat src = rgb;  // Shares rgb's pixels unless shrunk below.
    const int longer = std::max(rgb.cols, rgb.rows);
    if (max_side > 0 && static_cast<uint32_t>(longer) > max_side) {
      const double scale = static_cast<double>(max_side) / longer;
      const auto scaled = [&](int side) {
        return std::max(1, static_cast<int>(std::lround(side * scale)));
      };
      // The longer side gets max_side exactly, not a rounded product.
      const cv::Size size = rgb.cols >= rgb.rows
                                ? cv::Size(static_cast<int>(max_side), scaled(rgb.rows))
                                : cv::Size(scaled(rgb.cols), static_cast<int>(max_side));
      cv::Mat shrunk;
      cv::resize(rgb, shrunk, size, 0, 0, cv::INTER_AREA);
      src = shrunk;
    }
    cv::Mat bgr;
    cv::cvtColor(src, bgr, cv::COLOR_RGB2BGR);
    std::vector<uint8_t> bytes;
    if (!cv::imencode(extension, bgr, bytes, params)) {
      return InternalError(std::string("encode: ") + ImageEncodingName(encoding) +
                           " encoder failed for " + Dims(bgr.cols, bgr.rows));
    }
    return std::string(bytes.begin(), bytes.end());
  } catch (const std::exception& e) {
    return InternalError(std::string("encode: ") + ImageEncodingName(encoding) +
                         " failed: " + e.what());
  }
}

}  // namespace ar3l

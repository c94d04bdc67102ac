#include "common/image.h"

#include <gtest/gtest.h>
#include <png.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <csetjmp>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <initializer_list>
#include <iterator>
#include <limits>
#include <map>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <ostream>
#include <random>
#include <string>
#include <vector>

// jpeglib.h uses FILE and size_t without declaring them: after <cstdio>.
#include <jpeglib.h>

namespace ar3l {
namespace {

// ---- byte helpers ----------------------------------------------------------------------------

const uint8_t* Bytes(const std::string& s) { return reinterpret_cast<const uint8_t*>(s.data()); }

ImageView Encoded(ImageEncoding encoding, const std::string& bytes, uint32_t width = 0,
                  uint32_t height = 0) {
  return ImageView{encoding, Bytes(bytes), bytes.size(), width, height};
}

ImageView Raw(const std::vector<uint8_t>& bytes, uint32_t width, uint32_t height) {
  return ImageView{ImageEncoding::kRawRgb8, bytes.data(), bytes.size(), width, height};
}

// Table-driven, so it is independent of the bitwise one in image.cc.
uint32_t TestCrc32(const std::string& s) {
  static const std::array<uint32_t, 256> table = [] {
    std::array<uint32_t, 256> t{};
    for (uint32_t n = 0; n < 256; ++n) {
      uint32_t c = n;
      for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      t[n] = c;
    }
    return t;
  }();
  uint32_t crc = 0xFFFFFFFFu;
  for (unsigned char ch : s) crc = table[(crc ^ ch) & 0xFF] ^ (crc >> 8);
  return ~crc;
}

std::string Be32(uint32_t v) {
  return {static_cast<char>(v >> 24), static_cast<char>(v >> 16), static_cast<char>(v >> 8),
          static_cast<char>(v)};
}

std::string Le16(uint16_t v) { return {static_cast<char>(v & 0xFF), static_cast<char>(v >> 8)}; }

std::string PngChunk(const std::string& type, const std::string& data) {
  return Be32(static_cast<uint32_t>(data.size())) + type + data + Be32(TestCrc32(type + data));
}

std::string Ihdr(uint32_t width, uint32_t height, int bit_depth, int color_type) {
  std::string d = Be32(width) + Be32(height);
  d += {static_cast<char>(bit_depth), static_cast<char>(color_type), 0, 0, 0};
  return PngChunk("IHDR", d);
}

// zlib stream of stored (uncompressed) deflate blocks: lets the test build any PNG layout
// without depending on OpenCV's encoder.
std::string StoredZlib(const std::string& raw) {
  std::string out = "\x78\x01";
  size_t pos = 0;
  do {
    const size_t n = std::min<size_t>(65535, raw.size() - pos);
    out += static_cast<char>(pos + n == raw.size() ? 1 : 0);
    out += Le16(static_cast<uint16_t>(n)) + Le16(static_cast<uint16_t>(~n));
    out += raw.substr(pos, n);
    pos += n;
  } while (pos < raw.size());
  uint32_t a = 1, b = 0;
  for (unsigned char ch : raw) {
    a = (a + ch) % 65521;
    b = (b + a) % 65521;
  }
  return out + Be32((b << 16) | a);
}

const std::string kPngSig = "\x89PNG\r\n\x1a\n";

// `rows` holds height rows of unfiltered samples; filter byte 0 is prepended to each.
std::string MakePng(uint32_t width, uint32_t height, int bit_depth, int color_type,
                    const std::string& rows, const std::string& plte = "") {
  const size_t row_bytes = rows.size() / height;
  std::string filtered;
  for (uint32_t y = 0; y < height; ++y) filtered += '\0' + rows.substr(y * row_bytes, row_bytes);
  std::string png = kPngSig + Ihdr(width, height, bit_depth, color_type);
  if (!plte.empty()) png += PngChunk("PLTE", plte);
  return png + PngChunk("IDAT", StoredZlib(filtered)) + PngChunk("IEND", "");
}

// Same pixel value everywhere, `sample` bytes per pixel repeated.
std::string MakeUniformPng(uint32_t width, uint32_t height, int bit_depth, int color_type,
                           const std::string& sample, const std::string& plte = "") {
  std::string rows;
  for (uint32_t i = 0; i < width * height; ++i) rows += sample;
  return MakePng(width, height, bit_depth, color_type, rows, plte);
}

std::string CvEncode(const cv::Mat& bgr, const std::string& ext, std::vector<int> params = {}) {
  std::vector<uint8_t> buf;
  EXPECT_TRUE(cv::imencode(ext, bgr, buf, params));
  return std::string(buf.begin(), buf.end());
}

// RGB test image with distinct values per channel and position.
cv::Mat Pattern(int width, int height, unsigned seed = 7) {
  cv::Mat rgb(height, width, CV_8UC3);
  cv::RNG rng(seed);
  rng.fill(rgb, cv::RNG::UNIFORM, 0, 256);
  return rgb;
}

cv::Mat Smooth(int width, int height) {
  cv::Mat rgb(height, width, CV_8UC3);
  for (int y = 0; y < height; ++y) {
    for (int x = 0; x < width; ++x) {
      rgb.at<cv::Vec3b>(y, x) = cv::Vec3b(static_cast<uint8_t>(255 * x / width),
                                          static_cast<uint8_t>(255 * y / height), 128);
    }
  }
  return rgb;
}

std::string EncodeRgbWithCv(const cv::Mat& rgb, const std::string& ext,
                            std::vector<int> params = {}) {
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  return CvEncode(bgr, ext, std::move(params));
}

constexpr float kSentinel = -12345.0f;
// The documented scaling; within one ulp of v / 255 and exactly 1.0f for 255.
constexpr float kScale = 1.0f / 255.0f;

// Reference CHW computed the slow, obvious way.
std::vector<float> ReferenceChw(const cv::Mat& rgb, int width, int height, int interpolation) {
  cv::Mat resized;
  cv::resize(rgb, resized, cv::Size(width, height), 0, 0, interpolation);
  std::vector<float> out(3u * width * height);
  for (int c = 0; c < 3; ++c)
    for (int y = 0; y < height; ++y)
      for (int x = 0; x < width; ++x)
        out[(c * height + y) * width + x] = resized.at<cv::Vec3b>(y, x)[c] * kScale;
  return out;
}

std::vector<uint8_t> MatBytes(const cv::Mat& rgb) {
  cv::Mat c = rgb.clone();
  return std::vector<uint8_t>(c.data, c.data + c.total() * c.elemSize());
}

// ---- names and probing -----------------------------------------------------------------------

TEST(ImageEncodingTest, Names) {
  EXPECT_STREQ(ImageEncodingName(ImageEncoding::kRawRgb8), "raw");
  EXPECT_STREQ(ImageEncodingName(ImageEncoding::kPng), "png");
  EXPECT_STREQ(ImageEncodingName(ImageEncoding::kJpeg), "jpeg");
  EXPECT_STREQ(ImageEncodingName(static_cast<ImageEncoding>(42)), "unknown");
}

TEST(TestHelpersTest, Crc32KnownVector) { EXPECT_EQ(TestCrc32("123456789"), 0xCBF43926u); }

TEST(ProbeTest, PngAndJpegSizes) {
  const cv::Mat rgb = Smooth(37, 21);
  const std::string png = EncodeRgbWithCv(rgb, ".png");
  const std::string jpeg = EncodeRgbWithCv(rgb, ".jpg");
  const std::string progressive = EncodeRgbWithCv(rgb, ".jpg", {cv::IMWRITE_JPEG_PROGRESSIVE, 1});
  for (const auto& [bytes, encoding] :
       {std::pair{png, ImageEncoding::kPng}, std::pair{jpeg, ImageEncoding::kJpeg},
        std::pair{progressive, ImageEncoding::kJpeg}}) {
    StatusOr<ImageSize> size = ProbeImageSize(Bytes(bytes), bytes.size(), encoding);
    ASSERT_TRUE(size.ok()) << size.status().ToString();
    EXPECT_EQ(size->width, 37u);
    EXPECT_EQ(size->height, 21u);
  }
}

// DHT (C4), JPG (C8) and DAC (CC) sit in the SOF range but are not frame headers: a prober
// that took their bytes for dimensions would report 0x4242-ish sizes here.
TEST(ProbeTest, JpegSkipsNonSofMarkersInSofRange) {
  const std::string jpeg = EncodeRgbWithCv(Smooth(40, 30), ".jpg");
  const std::string fake = std::string("\x08\x42\x42\x42\x42\x03\x00\x00", 8);
  for (char marker : {'\xC4', '\xC8', '\xCC'}) {
    std::string patched = jpeg.substr(0, 2) + '\xFF' + marker + '\x00' + '\x0A' + fake +
                          "\xFF\xFF" /* fill bytes */ + jpeg.substr(2);
    StatusOr<ImageSize> size = ProbeImageSize(Bytes(patched), patched.size(), ImageEncoding::kJpeg);
    ASSERT_TRUE(size.ok()) << size.status().ToString();
    EXPECT_EQ(size->width, 40u);
    EXPECT_EQ(size->height, 30u);
  }
}

TEST(ProbeTest, RawHasNoHeader) {
  const uint8_t bytes[3] = {1, 2, 3};
  StatusOr<ImageSize> size = ProbeImageSize(bytes, 3, ImageEncoding::kRawRgb8);
  ASSERT_FALSE(size.ok());
  EXPECT_EQ(size.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(size.status().message().find("no header"), std::string::npos);
}

// Every prefix of a valid header must fail cleanly (no out-of-bounds read; run under ASan).
TEST(ProbeTest, EveryTruncatedHeaderIsRejected) {
  const std::string png = EncodeRgbWithCv(Smooth(8, 8), ".png");
  const std::string jpeg = EncodeRgbWithCv(Smooth(8, 8), ".jpg");
  for (size_t n = 0; n < 33; ++n) {
    std::vector<uint8_t> prefix(png.begin(), png.begin() + n);  // Exact-size heap copy.
    EXPECT_FALSE(ProbeImageSize(prefix.data(), n, ImageEncoding::kPng).ok()) << n;
  }
  StatusOr<ImageSize> full = ProbeImageSize(Bytes(jpeg), jpeg.size(), ImageEncoding::kJpeg);
  ASSERT_TRUE(full.ok());
  const size_t sof = jpeg.find("\xFF\xC0");
  ASSERT_NE(sof, std::string::npos);
  for (size_t n = 0; n < sof + 10; ++n) {
    std::vector<uint8_t> prefix(jpeg.begin(), jpeg.begin() + n);
    EXPECT_FALSE(ProbeImageSize(prefix.data(), n, ImageEncoding::kJpeg).ok()) << n;
  }
}

// ---- raw frames ------------------------------------------------------------------------------

TEST(RawTest, KnownTwoByTwoToChwExact) {
  // Row-major HWC: red, green / blue, (51, 102, 204).
  const std::vector<uint8_t> pixels = {255, 0, 0, 0, 255, 0, 0, 0, 255, 51, 102, 204};
  std::vector<float> chw(12, kSentinel);
  ASSERT_TRUE(PrepareFrame(Raw(pixels, 2, 2), {}, 2, 2, chw.data()).ok());
  const std::vector<float> expected = {
      1.0f, 0.0f, 0.0f, 0.2f,  // R plane
      0.0f, 1.0f, 0.0f, 0.4f,  // G plane
      0.0f, 0.0f, 1.0f, 0.8f,  // B plane
  };
  for (size_t i = 0; i < expected.size(); ++i) EXPECT_FLOAT_EQ(chw[i], expected[i]) << i;
  EXPECT_EQ(chw[0], 1.0f);  // Exactly, not just nearly.
}

TEST(RawTest, NonSquareLayoutIsRowMajor) {
  // 3 wide, 2 high; R encodes the pixel index so a width/height swap shows.
  std::vector<uint8_t> pixels;
  for (int i = 0; i < 6; ++i) {
    pixels.push_back(static_cast<uint8_t>(i));
    pixels.push_back(static_cast<uint8_t>(10 * i));
    pixels.push_back(7);
  }
  std::vector<float> chw(18, kSentinel);
  ASSERT_TRUE(PrepareFrame(Raw(pixels, 3, 2), {}, 3, 2, chw.data()).ok());
  for (int i = 0; i < 6; ++i) {
    EXPECT_FLOAT_EQ(chw[i], i / 255.0f);
    EXPECT_FLOAT_EQ(chw[6 + i], 10 * i / 255.0f);
    EXPECT_FLOAT_EQ(chw[12 + i], 7 / 255.0f);
  }
}

TEST(RawTest, DecodeRgbOwnsACopy) {
  std::vector<uint8_t> pixels = {255, 0, 0, 0, 255, 0, 0, 0, 255, 1, 2, 3};
  StatusOr<cv::Mat> rgb = DecodeRgb(Raw(pixels, 2, 2), {});
  ASSERT_TRUE(rgb.ok()) << rgb.status().ToString();
  EXPECT_EQ(rgb->type(), CV_8UC3);
  EXPECT_TRUE(rgb->isContinuous());
  EXPECT_NE(rgb->data, pixels.data());
  std::fill(pixels.begin(), pixels.end(), 0);
  EXPECT_EQ(rgb->at<cv::Vec3b>(0, 0), cv::Vec3b(255, 0, 0));
  EXPECT_EQ(rgb->at<cv::Vec3b>(1, 1), cv::Vec3b(1, 2, 3));
}

TEST(RawTest, ModelSizeIsExactWithoutResize) {
  const cv::Mat rgb = Pattern(84, 84);
  const std::vector<uint8_t> bytes = MatBytes(rgb);
  std::vector<float> chw(3 * 84 * 84);
  ASSERT_TRUE(PrepareFrame(Raw(bytes, 84, 84), {}, 84, 84, chw.data()).ok());
  for (int c = 0; c < 3; ++c)
    for (int i = 0; i < 84 * 84; ++i) ASSERT_EQ(chw[c * 84 * 84 + i], bytes[3 * i + c] * kScale);
}

// ---- encoded frames --------------------------------------------------------------------------

TEST(EncodedTest, PngRoundTripIsExact) {
  const cv::Mat rgb = Pattern(16, 12);
  const std::string png = EncodeRgbWithCv(rgb, ".png");
  StatusOr<cv::Mat> decoded = DecodeRgb(Encoded(ImageEncoding::kPng, png), {});
  ASSERT_TRUE(decoded.ok()) << decoded.status().ToString();
  EXPECT_EQ(decoded->type(), CV_8UC3);
  EXPECT_TRUE(decoded->isContinuous());
  EXPECT_EQ(cv::norm(*decoded, rgb, cv::NORM_INF), 0.0);
}

TEST(EncodedTest, GivenMatchingSizeIsAccepted) {
  const std::string png = EncodeRgbWithCv(Pattern(16, 12), ".png");
  EXPECT_TRUE(DecodeRgb(Encoded(ImageEncoding::kPng, png, 16, 12), {}).ok());
}

TEST(EncodedTest, JpegRoundTripIsClose) {
  const cv::Mat rgb = Smooth(64, 48);
  const std::string jpeg = EncodeRgbWithCv(rgb, ".jpg", {cv::IMWRITE_JPEG_QUALITY, 95});
  StatusOr<cv::Mat> decoded = DecodeRgb(Encoded(ImageEncoding::kJpeg, jpeg), {});
  ASSERT_TRUE(decoded.ok()) << decoded.status().ToString();
  ASSERT_EQ(decoded->size(), rgb.size());
  EXPECT_LT(cv::norm(*decoded, rgb, cv::NORM_L1) / rgb.total() / 3, 2.0);
}

TEST(EncodedTest, JpegPureRedStaysInChannelZero) {
  const cv::Mat red(16, 16, CV_8UC3, cv::Scalar(255, 0, 0));  // RGB
  const std::string jpeg = EncodeRgbWithCv(red, ".jpg", {cv::IMWRITE_JPEG_QUALITY, 95});
  std::vector<float> chw(3 * 8 * 8);
  ASSERT_TRUE(PrepareFrame(Encoded(ImageEncoding::kJpeg, jpeg), {}, 8, 8, chw.data()).ok());
  EXPECT_GT(chw[0], 0.95f);
  EXPECT_LT(chw[64], 0.05f);
  EXPECT_LT(chw[128], 0.05f);
}

// ---- PNG layouts to RGB ----------------------------------------------------------------------

// Byte string from values, for PNG samples (16-bit ones are big-endian pairs).
std::string Px(std::initializer_list<int> bytes) {
  std::string s;
  for (int b : bytes) s += static_cast<char>(b);
  return s;
}

struct LayoutCase {
  const char* name;
  int bit_depth;
  int color_type;
  std::string sample;  // Bytes of one pixel as stored in the PNG.
  std::string plte;
  cv::Vec3b expected_rgb;
};

void PrintTo(const LayoutCase& c, std::ostream* os) { *os << c.name; }

class PngLayoutTest : public ::testing::TestWithParam<LayoutCase> {};

TEST_P(PngLayoutTest, ConvertsToRgb8) {
  const LayoutCase& c = GetParam();
  const std::string png = MakeUniformPng(5, 3, c.bit_depth, c.color_type, c.sample, c.plte);
  StatusOr<cv::Mat> rgb = DecodeRgb(Encoded(ImageEncoding::kPng, png), {});
  ASSERT_TRUE(rgb.ok()) << rgb.status().ToString();
  EXPECT_EQ(rgb->type(), CV_8UC3);
  EXPECT_EQ(rgb->cols, 5);
  EXPECT_EQ(rgb->rows, 3);
  EXPECT_TRUE(rgb->isContinuous());
  EXPECT_EQ(rgb->at<cv::Vec3b>(2, 4), c.expected_rgb);
  std::vector<float> chw(3 * 5 * 3);
  ASSERT_TRUE(PrepareFrame(Encoded(ImageEncoding::kPng, png), {}, 5, 3, chw.data()).ok());
  for (int ch = 0; ch < 3; ++ch) EXPECT_FLOAT_EQ(chw[ch * 15], c.expected_rgb[ch] / 255.0f);
}

// Color types: 0 gray, 2 RGB, 3 palette, 4 gray+alpha, 6 RGBA. Alpha is dropped.
INSTANTIATE_TEST_SUITE_P(
    Layouts, PngLayoutTest,
    ::testing::Values(
        LayoutCase{"Gray8", 8, 0, Px({77}), "", {77, 77, 77}},
        LayoutCase{"GrayAlpha8", 8, 4, Px({77, 10}), "", {77, 77, 77}},
        LayoutCase{"Rgb8Red", 8, 2, Px({255, 0, 0}), "", {255, 0, 0}},
        LayoutCase{"Rgb8Mixed", 8, 2, Px({10, 20, 30}), "", {10, 20, 30}},
        LayoutCase{"RgbaRed", 8, 6, Px({255, 0, 0, 128}), "", {255, 0, 0}},
        LayoutCase{"RgbaMixed", 8, 6, Px({10, 20, 30, 255}), "", {10, 20, 30}},
        LayoutCase{"Palette", 8, 3, Px({1}), Px({0, 0, 255, 255, 0, 0}), {255, 0, 0}},
        LayoutCase{"Gray16", 16, 0, Px({0x40, 0x40}), "", {64, 64, 64}},
        LayoutCase{"GrayAlpha16", 16, 4, Px({0xFF, 0xFF, 0, 1}), "", {255, 255, 255}},
        LayoutCase{"Rgb16Red", 16, 2, Px({0xFF, 0xFF, 0, 0, 0, 0}), "", {255, 0, 0}},
        LayoutCase{"Rgb16Mixed", 16, 2, Px({0x80, 0x80, 0x40, 0x40, 0, 0}), "", {128, 64, 0}},
        LayoutCase{"Rgba16Red", 16, 6, Px({0xFF, 0xFF, 0, 0, 0, 0, 0x12, 0x34}), "", {255, 0, 0}}),
    [](const ::testing::TestParamInfo<LayoutCase>& info) { return std::string(info.param.name); });

TEST(EncodedTest, OpenCvBgraPngIsRgbAfterDecode) {
  cv::Mat bgra(4, 4, CV_8UC4, cv::Scalar(30, 20, 10, 200));  // B, G, R, A
  const std::string png = CvEncode(bgra, ".png");
  StatusOr<cv::Mat> rgb = DecodeRgb(Encoded(ImageEncoding::kPng, png), {});
  ASSERT_TRUE(rgb.ok()) << rgb.status().ToString();
  EXPECT_EQ(rgb->at<cv::Vec3b>(0, 0), cv::Vec3b(10, 20, 30));
}

// ---- resize ----------------------------------------------------------------------------------

TEST(ResizeTest, ShrinkTo84x84MatchesInterArea) {
  const cv::Mat rgb = Pattern(200, 100);
  const std::string png = EncodeRgbWithCv(rgb, ".png");
  std::vector<float> chw(3 * 84 * 84 + 8, kSentinel);
  ASSERT_TRUE(PrepareFrame(Encoded(ImageEncoding::kPng, png), {}, 84, 84, chw.data()).ok());
  const std::vector<float> expected = ReferenceChw(rgb, 84, 84, cv::INTER_AREA);
  for (size_t i = 0; i < expected.size(); ++i) ASSERT_EQ(chw[i], expected[i]) << i;
  for (size_t i = expected.size(); i < chw.size(); ++i) EXPECT_EQ(chw[i], kSentinel);
}

TEST(ResizeTest, NonSquareConfigurableSize) {
  const cv::Mat rgb = Pattern(160, 120);
  const std::vector<uint8_t> bytes = MatBytes(rgb);
  constexpr int kW = 64, kH = 48;
  std::vector<float> chw(3 * kW * kH + 8, kSentinel);
  ASSERT_TRUE(PrepareFrame(Raw(bytes, 160, 120), {}, kW, kH, chw.data()).ok());
  const std::vector<float> expected = ReferenceChw(rgb, kW, kH, cv::INTER_AREA);
  for (size_t i = 0; i < expected.size(); ++i) ASSERT_EQ(chw[i], expected[i]) << i;
  for (size_t i = expected.size(); i < chw.size(); ++i) EXPECT_EQ(chw[i], kSentinel);
}

TEST(ResizeTest, UniformColorSurvivesResize) {
  const cv::Mat rgb(100, 200, CV_8UC3, cv::Scalar(10, 20, 30));
  std::vector<float> chw(3 * 84 * 84);
  ASSERT_TRUE(RgbToChwFloat(rgb, 84, 84, chw.data()).ok());
  for (int c = 0; c < 3; ++c)
    for (int i = 0; i < 84 * 84; ++i) ASSERT_FLOAT_EQ(chw[c * 84 * 84 + i], (c + 1) * 10 / 255.0f);
}

TEST(ResizeTest, EnlargeUsesLinear) {
  const cv::Mat rgb = Pattern(10, 6);
  std::vector<float> chw(3 * 30 * 20);
  ASSERT_TRUE(RgbToChwFloat(rgb, 30, 20, chw.data()).ok());
  EXPECT_EQ(chw, ReferenceChw(rgb, 30, 20, cv::INTER_LINEAR));
}

TEST(ResizeTest, RepeatedCallsWithChangingSizes) {
  // The resize buffer is reused; switching sizes must not leak stale rows.
  const cv::Mat a = Pattern(90, 90, 1), b = Pattern(50, 70, 2);
  for (int round = 0; round < 3; ++round) {
    std::vector<float> chw_a(3 * 84 * 84), chw_b(3 * 20 * 10);
    ASSERT_TRUE(RgbToChwFloat(a, 84, 84, chw_a.data()).ok());
    ASSERT_TRUE(RgbToChwFloat(b, 20, 10, chw_b.data()).ok());
    EXPECT_EQ(chw_a, ReferenceChw(a, 84, 84, cv::INTER_AREA));
    EXPECT_EQ(chw_b, ReferenceChw(b, 20, 10, cv::INTER_AREA));
  }
}

TEST(RgbToChwFloatTest, HandlesNonContinuousRoi) {
  const cv::Mat big = Pattern(40, 30);
  const cv::Mat roi = big(cv::Rect(5, 3, 20, 10));
  ASSERT_FALSE(roi.isContinuous());
  std::vector<float> chw(3 * 20 * 10);
  ASSERT_TRUE(RgbToChwFloat(roi, 20, 10, chw.data()).ok());
  EXPECT_EQ(chw, ReferenceChw(roi.clone(), 20, 10, cv::INTER_AREA));
}

TEST(RgbToChwFloatTest, RejectsBadArguments) {
  std::vector<float> chw(3 * 4 * 4, kSentinel);
  const cv::Mat rgb = Pattern(4, 4);
  struct Case {
    cv::Mat mat;
    int w, h;
    float* dst;
    const char* mention;
  };
  const Case cases[] = {
      {cv::Mat(), 4, 4, chw.data(), "8UC3"},
      {cv::Mat(4, 4, CV_8UC1, cv::Scalar(0)), 4, 4, chw.data(), "8UC1"},
      {cv::Mat(4, 4, CV_32FC3, cv::Scalar(0)), 4, 4, chw.data(), "32FC3"},
      {rgb, 0, 4, chw.data(), "0x4"},
      {rgb, 4, -1, chw.data(), "4x-1"},
      {rgb, 4, 4, nullptr, "null"},
  };
  for (const Case& c : cases) {
    Status s = RgbToChwFloat(c.mat, c.w, c.h, c.dst);
    EXPECT_EQ(s.code(), StatusCode::kInvalidArgument) << c.mention;
    EXPECT_NE(s.message().find(c.mention), std::string::npos) << s.message();
  }
  for (float v : chw) EXPECT_EQ(v, kSentinel);
}

// ---- encode ----------------------------------------------------------------------------------

ImageSize SizeOf(const std::string& bytes, ImageEncoding encoding) {
  StatusOr<ImageSize> size = ProbeImageSize(Bytes(bytes), bytes.size(), encoding);
  EXPECT_TRUE(size.ok()) << size.status().ToString();
  return size.ok() ? *size : ImageSize{};
}

TEST(EncodeRgbTest, PngIsLosslessAndRgb) {
  const cv::Mat rgb = Pattern(33, 17);
  StatusOr<std::string> png = EncodeRgb(rgb, ImageEncoding::kPng);
  ASSERT_TRUE(png.ok()) << png.status().ToString();
  StatusOr<cv::Mat> back = DecodeRgb(Encoded(ImageEncoding::kPng, *png), {});
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(cv::norm(*back, rgb, cv::NORM_INF), 0.0);
  // And through OpenCV's own reader, which yields BGR: red must come back in channel 2.
  const cv::Mat red(4, 4, CV_8UC3, cv::Scalar(255, 0, 0));
  StatusOr<std::string> red_png = EncodeRgb(red, ImageEncoding::kPng);
  ASSERT_TRUE(red_png.ok());
  const cv::Mat bgr =
      cv::imdecode(std::vector<uint8_t>(red_png->begin(), red_png->end()), cv::IMREAD_COLOR);
  EXPECT_EQ(bgr.at<cv::Vec3b>(0, 0), cv::Vec3b(0, 0, 255));
}

TEST(EncodeRgbTest, DownscaleKeepsAspectAndMaxSide) {
  struct Case {
    int w, h;
    uint32_t max_side;
    uint32_t want_w, want_h;
  };
  const Case cases[] = {
      {300, 200, 150, 150, 100},  // landscape
      {200, 300, 150, 100, 150},  // portrait
      {301, 77, 100, 100, 26},    // 77 * 100 / 301 = 25.6
      {1000, 3, 100, 100, 1},     // never below one pixel
      {50, 40, 100, 50, 40},      // never enlarged
      {120, 120, 120, 120, 120},  // already at the limit
      {300, 200, 0, 300, 200},    // 0 keeps the size
  };
  for (const Case& c : cases) {
    for (ImageEncoding encoding : {ImageEncoding::kPng, ImageEncoding::kJpeg}) {
      StatusOr<std::string> bytes = EncodeRgb(Smooth(c.w, c.h), encoding, 85, c.max_side);
      ASSERT_TRUE(bytes.ok()) << bytes.status().ToString();
      const ImageSize size = SizeOf(*bytes, encoding);
      EXPECT_EQ(size.width, c.want_w) << c.w << "x" << c.h << " max " << c.max_side;
      EXPECT_EQ(size.height, c.want_h) << c.w << "x" << c.h << " max " << c.max_side;
    }
  }
}

TEST(EncodeRgbTest, JpegQualityChangesSize) {
  const cv::Mat rgb = Pattern(64, 64);
  StatusOr<std::string> low = EncodeRgb(rgb, ImageEncoding::kJpeg, 10);
  StatusOr<std::string> high = EncodeRgb(rgb, ImageEncoding::kJpeg, 100);
  ASSERT_TRUE(low.ok() && high.ok());
  EXPECT_LT(low->size(), high->size());
}

TEST(EncodeRgbTest, RejectsBadArguments) {
  const cv::Mat rgb = Pattern(8, 8);
  struct Case {
    cv::Mat mat;
    ImageEncoding encoding;
    int quality;
    const char* mention;
  };
  const Case cases[] = {
      {cv::Mat(), ImageEncoding::kPng, 90, "8UC3"},
      {cv::Mat(8, 8, CV_8UC4, cv::Scalar(0)), ImageEncoding::kPng, 90, "8UC4"},
      {rgb, ImageEncoding::kRawRgb8, 90, "raw"},
      {rgb, static_cast<ImageEncoding>(42), 90, "unknown image encoding 42"},
      {rgb, ImageEncoding::kJpeg, 0, "quality 0"},
      {rgb, ImageEncoding::kJpeg, 101, "quality 101"},
  };
  for (const Case& c : cases) {
    StatusOr<std::string> out = EncodeRgb(c.mat, c.encoding, c.quality);
    ASSERT_FALSE(out.ok()) << c.mention;
    EXPECT_EQ(out.status().code(), StatusCode::kInvalidArgument) << c.mention;
    EXPECT_NE(out.status().message().find(c.mention), std::string::npos) << out.status().message();
  }
}

// ---- bad input table -------------------------------------------------------------------------

// An encoder-made PNG with its IHDR dimensions rewritten (CRC recomputed): a real file that
// claims to be huge. Decoding would fail, so being rejected for size proves the header check
// ran first.
std::string PngClaiming(uint32_t width, uint32_t height) {
  std::string png = CvEncode(cv::Mat(8, 8, CV_8UC3, cv::Scalar(0, 0, 0)), ".png");
  png.replace(8, 25, Ihdr(width, height, 8, 2));
  return png;
}

const std::string& SmallPng() {
  static const std::string png = EncodeRgbWithCv(Pattern(4, 4), ".png");
  return png;
}

const std::string& SmallJpeg() {
  static const std::string jpeg = EncodeRgbWithCv(Pattern(64, 64), ".jpg");
  return jpeg;
}

const std::string& BlackPng5000() {
  static const std::string png =
      CvEncode(cv::Mat::zeros(5000, 5000, CV_8UC1), ".png", {cv::IMWRITE_PNG_COMPRESSION, 9});
  return png;
}

std::string RandomBytes(size_t n) {
  std::mt19937 rng(1234);
  std::string s(n, '\0');
  for (char& ch : s) ch = static_cast<char>(rng() & 0xFF);
  return s;
}

// Flips bytes inside the IDAT payload; the chunk CRC no longer matches.
std::string CorruptPngBody() {
  std::string png = EncodeRgbWithCv(Pattern(32, 32), ".png");
  const size_t idat = png.find("IDAT");
  for (size_t i = idat + 10; i < idat + 40; ++i) png[i] = static_cast<char>(png[i] ^ 0x5A);
  return png;
}

// Zeroes the Huffman table definitions; libjpeg refuses the scan.
std::string CorruptJpegTables() {
  std::string jpeg = SmallJpeg();
  for (size_t pos = jpeg.find("\xFF\xC4"); pos != std::string::npos;
       pos = jpeg.find("\xFF\xC4", pos + 2)) {
    const size_t length = (uint8_t(jpeg[pos + 2]) << 8) | uint8_t(jpeg[pos + 3]);
    for (size_t i = pos + 5; i < pos + 2 + length; ++i) jpeg[i] = '\0';
  }
  return jpeg;
}

std::string JpegWithZeroHeight() {
  std::string jpeg = SmallJpeg();
  const size_t sof = jpeg.find("\xFF\xC0");
  jpeg[sof + 5] = '\0';
  jpeg[sof + 6] = '\0';
  return jpeg;
}

struct BadCase {
  std::string name;
  ImageEncoding encoding;
  std::function<std::string()> bytes;
  uint32_t width = 0;
  uint32_t height = 0;
  DecodeLimits limits = {};
  std::vector<std::string> mentions;
  StatusCode code = StatusCode::kInvalidArgument;
};

void PrintTo(const BadCase& c, std::ostream* os) { *os << c.name; }

std::vector<BadCase> BadCases() {
  using E = ImageEncoding;
  const auto empty = [] { return std::string(); };
  const auto raw = [](size_t n) { return [n] { return std::string(n, '\x7F'); }; };
  DecodeLimits side100;
  side100.max_side = 100;
  DecodeLimits pixels100;
  pixels100.max_pixels = 100;
  DecodeLimits pixels65536;
  pixels65536.max_pixels = 65536;
  return {
      {"RawEmpty", E::kRawRgb8, empty, 2, 2, {}, {"raw frame", "empty"}},
      {"PngEmpty", E::kPng, empty, 0, 0, {}, {"png", "empty"}},
      {"JpegEmpty", E::kJpeg, empty, 0, 0, {}, {"jpeg", "empty"}},
      {"PngSignatureOnly", E::kPng, [] { return kPngSig; }, 0, 0, {}, {"8 bytes", "IHDR"}},
      {"PngHeaderOnly",
       E::kPng,
       [] { return SmallPng().substr(0, 33); },
       0,
       0,
       {},
       {"png", "corrupt or truncated", "33 bytes"}},
      {"PngTruncatedHalf",
       E::kPng,
       [] { return SmallPng().substr(0, SmallPng().size() / 2); },
       0,
       0,
       {},
       {"png", "corrupt or truncated"}},
      {"PngCorruptBody", E::kPng, CorruptPngBody, 0, 0, {}, {"png", "corrupt"}},
      {"PngCorruptIhdrCrc",
       E::kPng,
       [] {
         std::string png = SmallPng();
         png[17] = '\x05';  // Width 4 -> 0x00050004, CRC left stale.
         return png;
       },
       0,
       0,
       {},
       {"png", "CRC"}},
      {"PngFirstChunkNotIhdr",
       E::kPng,
       [] { return kPngSig + PngChunk("tEXt", "0123456789abc") + SmallPng().substr(8); },
       0,
       0,
       {},
       {"IHDR"}},
      {"JpegTruncatedHalf",
       E::kJpeg,
       [] { return SmallJpeg().substr(0, SmallJpeg().size() / 2); },
       0,
       0,
       {},
       {"jpeg", "truncated"}},
      {"JpegHeaderOnly",
       E::kJpeg,
       [] { return SmallJpeg().substr(0, 12); },
       0,
       0,
       {},
       {"jpeg", "truncated"}},
      {"JpegCorruptTables", E::kJpeg, CorruptJpegTables, 0, 0, {}, {"jpeg", "decode failed"}},
      {"JpegZeroHeightDnl", E::kJpeg, JpegWithZeroHeight, 0, 0, {}, {"jpeg", "DNL"}},
      {"RandomBytesAsPng",
       E::kPng,
       [] { return RandomBytes(256); },
       0,
       0,
       {},
       {"png", "signature"}},
      {"RandomBytesAsJpeg", E::kJpeg, [] { return RandomBytes(256); }, 0, 0, {}, {"jpeg", "SOI"}},
      {"PngClaimedAsJpeg",
       E::kJpeg,
       [] { return SmallPng(); },
       0,
       0,
       {},
       {"jpeg", "looks like png"}},
      {"JpegClaimedAsPng",
       E::kPng,
       [] { return SmallJpeg(); },
       0,
       0,
       {},
       {"png", "looks like jpeg"}},
      {"RawTooFewBytes", E::kRawRgb8, raw(10), 2, 2, {}, {"10 bytes", "expected 12", "2x2x3"}},
      {"RawTooManyBytes", E::kRawRgb8, raw(13), 2, 2, {}, {"13 bytes", "expected 12", "2x2x3"}},
      {"RawZeroWidth", E::kRawRgb8, raw(6), 0, 2, {}, {"zero dimension", "0x2"}},
      {"RawZeroHeight", E::kRawRgb8, raw(6), 2, 0, {}, {"zero dimension", "2x0"}},
      {"RawSideOverDefaultMax",
       E::kRawRgb8,
       raw(3 * 20000),
       20000,
       1,
       {},
       {"20000x1", "max side of 16384"}},
      {"RawSideOverCustomMax",
       E::kRawRgb8,
       raw(3 * 101),
       101,
       1,
       side100,
       {"101x1", "max side of 100"}},
      {"RawOverPixelLimit",
       E::kRawRgb8,
       raw(3 * 110),
       11,
       10,
       pixels100,
       {"11x10", "110 pixels", "limit of 100"}},
      {"PngZeroWidth",
       E::kPng,
       [] { return PngClaiming(0, 4); },
       0,
       0,
       {},
       {"png", "zero dimension 0x4"}},
      {"PngBombHugeSides",
       E::kPng,
       [] { return PngClaiming(100000, 100000); },
       0,
       0,
       {},
       {"png", "100000x100000", "max side"}},
      {"PngBombUnderSideLimit",
       E::kPng,
       [] { return PngClaiming(16000, 16000); },
       0,
       0,
       {},
       {"png", "16000x16000", "256000000 pixels", "limit of 16777216"}},
      {"PngReal5000x5000Black",
       E::kPng,
       BlackPng5000,
       0,
       0,
       {},
       {"png", "5000x5000", "25000000 pixels", "limit of 16777216"}},
      {"PngOverCustomPixelLimit",
       E::kPng,
       [] { return EncodeRgbWithCv(Smooth(300, 300), ".png"); },
       0,
       0,
       pixels65536,
       {"png", "300x300", "90000 pixels", "limit of 65536"}},
      {"PngSizeMismatch",
       E::kPng,
       [] { return SmallPng(); },
       5,
       4,
       {},
       {"png", "request says 5x4", "image is 4x4"}},
      {"PngSizeHalfGiven",
       E::kPng,
       [] { return SmallPng(); },
       4,
       0,
       {},
       {"request says 4x0", "image is 4x4"}},
      {"JpegSizeMismatch",
       E::kJpeg,
       [] { return SmallJpeg(); },
       64,
       65,
       {},
       {"jpeg", "request says 64x65", "image is 64x64"}},
      {"UnknownEncoding",
       static_cast<E>(42),
       [] { return SmallPng(); },
       0,
       0,
       {},
       {"unknown image encoding 42"}},
  };
}

class BadInputTest : public ::testing::TestWithParam<BadCase> {};

TEST_P(BadInputTest, RejectedWithClearMessage) {
  const BadCase& c = GetParam();
  const std::string bytes = c.bytes();
  // Exact-size heap copy so ASan sees any read past the end.
  std::vector<uint8_t> data(bytes.begin(), bytes.end());
  const ImageView view{c.encoding, data.empty() ? nullptr : data.data(), data.size(), c.width,
                       c.height};

  StatusOr<cv::Mat> decoded = DecodeRgb(view, c.limits);
  ASSERT_FALSE(decoded.ok());
  EXPECT_EQ(decoded.status().code(), c.code) << decoded.status().ToString();
  for (const std::string& m : c.mentions) {
    EXPECT_NE(decoded.status().message().find(m), std::string::npos)
        << "'" << m << "' missing from: " << decoded.status().message();
  }

  std::vector<float> chw(3 * 8 * 8, kSentinel);
  Status prepared = PrepareFrame(view, c.limits, 8, 8, chw.data());
  EXPECT_EQ(prepared.code(), decoded.status().code());
  EXPECT_EQ(prepared.message(), decoded.status().message());
  for (float v : chw) ASSERT_EQ(v, kSentinel) << "output written on error";
}

INSTANTIATE_TEST_SUITE_P(Table, BadInputTest, ::testing::ValuesIn(BadCases()),
                         [](const ::testing::TestParamInfo<BadCase>& info) {
                           return info.param.name;
                         });

TEST(RobustnessTest, NullDataWithNonZeroSize) {
  for (ImageEncoding encoding :
       {ImageEncoding::kRawRgb8, ImageEncoding::kPng, ImageEncoding::kJpeg}) {
    StatusOr<cv::Mat> out = DecodeRgb(ImageView{encoding, nullptr, 12, 2, 2}, {});
    ASSERT_FALSE(out.ok());
    EXPECT_EQ(out.status().code(), StatusCode::kInvalidArgument);
    EXPECT_NE(out.status().message().find("null"), std::string::npos) << out.status().message();
  }
}

// Random damage to valid files: never an exception, never a wrong-typed success.
TEST(RobustnessTest, MutatedFilesNeverThrow) {
  std::mt19937 rng(99);
  const std::string sources[] = {EncodeRgbWithCv(Pattern(24, 16), ".png"),
                                 EncodeRgbWithCv(Smooth(24, 16), ".jpg")};
  const ImageEncoding encodings[] = {ImageEncoding::kPng, ImageEncoding::kJpeg};
  for (int i = 0; i < 300; ++i) {
    const int which = i % 2;
    std::string bytes = sources[which];
    const int flips = 1 + static_cast<int>(rng() % 8);
    for (int f = 0; f < flips; ++f) bytes[rng() % bytes.size()] = static_cast<char>(rng());
    if (rng() % 3 == 0) bytes.resize(rng() % bytes.size());
    std::vector<uint8_t> data(bytes.begin(), bytes.end());
    const ImageView view{encodings[which], data.empty() ? nullptr : data.data(), data.size(), 0, 0};
    StatusOr<cv::Mat> out = cv::Mat();
    ASSERT_NO_THROW(out = DecodeRgb(view, {})) << i;
    if (out.ok()) {
      EXPECT_EQ(out->type(), CV_8UC3);
    } else {
      EXPECT_EQ(out.status().code(), StatusCode::kInvalidArgument) << out.status().ToString();
    }
  }
}

// ---- PNG errors stay out of stderr (issue item 14) ---------------------------------------------

// What `body` writes to file descriptor 2 (libpng's default handlers fprintf to stderr, which
// is unbuffered, so it reaches the descriptor at once).
std::string CaptureStderr(const std::function<void()>& body) {
  std::fflush(stderr);
  FILE* capture = std::tmpfile();
  if (capture == nullptr) {
    ADD_FAILURE() << "tmpfile failed";
    return "";
  }
  const int saved = ::dup(2);
  ::dup2(::fileno(capture), 2);
  body();
  std::fflush(stderr);
  ::dup2(saved, 2);
  ::close(saved);
  std::rewind(capture);
  std::string out;
  char buffer[4096];
  for (size_t n; (n = std::fread(buffer, 1, sizeof(buffer), capture)) > 0;) out.append(buffer, n);
  std::fclose(capture);
  return out;
}

// A valid PNG whose IDAT holds `zlib` (with a correct chunk CRC).
std::string PngWithIdat(const std::string& zlib) {
  return kPngSig + Ihdr(4, 4, 8, 2) + PngChunk("IDAT", zlib) + PngChunk("IEND", "");
}

TEST(PngErrorsTest, CorruptAndTruncatedPngsWriteNothingToStderr) {
  std::string bad_filter_rows;
  for (int y = 0; y < 4; ++y) bad_filter_rows += '\x09' + std::string(12, '\x10');  // filter 9
  const struct {
    const char* name;
    std::string bytes;
    const char* reason;  // libpng's, after the common prefix
  } cases[] = {
      {"truncated in IDAT", SmallPng().substr(0, SmallPng().size() / 2), "unexpected end of data"},
      {"header only", SmallPng().substr(0, 33), "unexpected end of data"},
      {"no IEND", SmallPng().substr(0, SmallPng().size() - 12), "unexpected end of data"},
      {"corrupt IDAT", CorruptPngBody(), "IDAT: "},  // zlib notices before the CRC check
      {"bad zlib", PngWithIdat("\x78\x01 not deflate data"), "IDAT: "},
      {"bad filter", PngWithIdat(StoredZlib(bad_filter_rows)), "bad adaptive filter value"},
  };
  for (const auto& c : cases) {
    StatusOr<cv::Mat> decoded = cv::Mat();
    const std::string err =
        CaptureStderr([&] { decoded = DecodeRgb(Encoded(ImageEncoding::kPng, c.bytes), {}); });
    EXPECT_EQ(err, "") << c.name;
    ASSERT_FALSE(decoded.ok()) << c.name;
    EXPECT_EQ(decoded.status().code(), StatusCode::kInvalidArgument);
    const std::string prefix = "png: decode failed, corrupt or truncated data (" +
                               std::to_string(c.bytes.size()) + " bytes): ";
    EXPECT_EQ(decoded.status().message().rfind(prefix + c.reason, 0), 0u)
        << c.name << ": " << decoded.status().message();
  }
}

TEST(PngErrorsTest, WarningsWriteNothingToStderrAndTheImageDecodes) {
  // An ancillary chunk with a bad CRC: libpng skips it with a warning.
  const std::string png = SmallPng();
  std::string damaged =
      png.substr(0, 33) + PngChunk("tEXt", std::string("Comment\0x", 9)) + png.substr(33);
  damaged[33 + 8 + 9] ^= 0x01;  // its CRC
  StatusOr<cv::Mat> decoded = cv::Mat();
  const std::string err =
      CaptureStderr([&] { decoded = DecodeRgb(Encoded(ImageEncoding::kPng, damaged), {}); });
  EXPECT_EQ(err, "");
  ASSERT_TRUE(decoded.ok()) << decoded.status().ToString();
  EXPECT_EQ(MatBytes(*decoded), MatBytes(Pattern(4, 4)));
}

// ---- PNG decoding is what cv::imdecode gave ---------------------------------------------------

// PNG frames were decoded with cv::imdecode(IMREAD_UNCHANGED) and converted to RGB8 like this.
// It prints libpng's errors to stderr: the callers capture them.
cv::Mat FormerOpenCvDecode(const std::string& png) {
  const cv::Mat buffer(1, static_cast<int>(png.size()), CV_8U, const_cast<char*>(png.data()));
  cv::Mat decoded = cv::imdecode(buffer, cv::IMREAD_UNCHANGED);
  if (decoded.empty()) return decoded;
  if (decoded.depth() == CV_16U) decoded.convertTo(decoded, CV_8U, 1.0 / 257.0);
  static const std::map<int, int> kToRgb = {
      {1, cv::COLOR_GRAY2RGB}, {3, cv::COLOR_BGR2RGB}, {4, cv::COLOR_BGRA2RGB}};
  cv::Mat rgb;
  cv::cvtColor(decoded, rgb, kToRgb.at(decoded.channels()));
  return rgb;
}

struct PngLayout {
  int bit_depth = 8;
  int color_type = PNG_COLOR_TYPE_RGB;
  bool trns = false;       // a tRNS chunk (palette alphas, or one transparent gray/RGB value)
  bool interlace = false;  // Adam7
  bool gamma = false;      // gAMA 1.0 (OpenCV ignored it; sRGB-minded decoders do not)
};

std::string LayoutName(const PngLayout& layout) {
  return "bit depth " + std::to_string(layout.bit_depth) + ", color type " +
         std::to_string(layout.color_type) + (layout.trns ? ", tRNS" : "") +
         (layout.interlace ? ", Adam7" : "") + (layout.gamma ? ", gAMA" : "");
}

// Every valid combination of bit depth, color type, tRNS, interlacing and gAMA: 104.
std::vector<PngLayout> AllPngLayouts() {
  std::vector<PngLayout> layouts;
  for (int color_type : {0, 2, 3, 4, 6}) {
    for (int bit_depth : {1, 2, 4, 8, 16}) {
      const bool valid = color_type == PNG_COLOR_TYPE_GRAY      ? true
                         : color_type == PNG_COLOR_TYPE_PALETTE ? bit_depth <= 8
                                                                : bit_depth >= 8;
      if (!valid) continue;
      for (bool trns : {false, true}) {
        if (trns && (color_type & PNG_COLOR_MASK_ALPHA) != 0) continue;
        for (bool interlace : {false, true}) {
          for (bool gamma : {false, true}) {
            layouts.push_back({bit_depth, color_type, trns, interlace, gamma});
          }
        }
      }
    }
  }
  return layouts;
}

void AppendPngBytes(png_structp png, png_bytep data, size_t length) {
  static_cast<std::string*>(png_get_io_ptr(png))->append(reinterpret_cast<char*>(data), length);
}

// libpng's writer, for the layouts StoredZlib PNGs do not cover. `rows` are packed samples.
// Only pointers live in this frame: libpng errors longjmp here.
bool WritePngWithLibpng(std::string* out, int width, int height, const PngLayout& layout,
                        png_colorp palette, int palette_size, png_bytep trns_alpha,
                        png_color_16p trns_color, png_bytepp rows) {
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
  png_infop info = png_create_info_struct(png);
  if (setjmp(png_jmpbuf(png)) != 0) {
    png_destroy_write_struct(&png, &info);
    return false;
  }
  png_set_write_fn(png, out, AppendPngBytes, nullptr);
  png_set_IHDR(png, info, width, height, layout.bit_depth, layout.color_type,
               layout.interlace ? PNG_INTERLACE_ADAM7 : PNG_INTERLACE_NONE,
               PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
  if (palette_size > 0) png_set_PLTE(png, info, palette, palette_size);
  if (layout.trns) {
    png_set_tRNS(png, info, trns_alpha, trns_alpha != nullptr ? palette_size : 0, trns_color);
  }
  if (layout.gamma) png_set_gAMA(png, info, 1.0);
  png_write_info(png, info);
  png_write_image(png, rows);
  png_write_end(png, info);
  png_destroy_write_struct(&png, &info);
  return true;
}

// Random samples (and palette) in `layout`.
std::string RandomPng(const PngLayout& layout, int width, int height, unsigned seed) {
  std::mt19937 rng(seed);
  const int palette_size = layout.color_type == PNG_COLOR_TYPE_PALETTE ? 1 << layout.bit_depth : 0;
  std::vector<png_color> palette(palette_size);
  std::vector<png_byte> alphas(palette_size);
  for (png_color& color : palette) color = {png_byte(rng()), png_byte(rng()), png_byte(rng())};
  for (png_byte& alpha : alphas) alpha = png_byte(rng());
  png_color_16 transparent{0, 1, 2, 3, 1};  // index, red, green, blue, gray
  const int channels = layout.color_type == PNG_COLOR_TYPE_RGB          ? 3
                       : layout.color_type == PNG_COLOR_TYPE_RGB_ALPHA  ? 4
                       : layout.color_type == PNG_COLOR_TYPE_GRAY_ALPHA ? 2
                                                                        : 1;
  const size_t row_bytes = (size_t(width) * channels * layout.bit_depth + 7) / 8;
  std::vector<png_byte> pixels(row_bytes * height);
  for (png_byte& byte : pixels) byte = png_byte(rng());
  if (palette_size == 256) {
    for (png_byte& byte : pixels) byte = png_byte(byte % palette_size);
  }
  std::vector<png_bytep> rows(height);
  for (int y = 0; y < height; ++y) rows[y] = pixels.data() + y * row_bytes;
  std::string png;
  const bool written = WritePngWithLibpng(&png, width, height, layout, palette.data(), palette_size,
                                          palette_size > 0 ? alphas.data() : nullptr,
                                          palette_size > 0 ? nullptr : &transparent, rows.data());
  EXPECT_TRUE(written) << LayoutName(layout);
  return png;
}

TEST(PngDecodeTest, MatchesTheFormerOpenCvDecodeForEveryLayout) {
  const std::vector<PngLayout> layouts = AllPngLayouts();
  ASSERT_EQ(layouts.size(), 104u);
  unsigned seed = 1;
  for (const PngLayout& layout : layouts) {
    const std::string png = RandomPng(layout, 37, 19, seed++);
    StatusOr<cv::Mat> decoded = DecodeRgb(Encoded(ImageEncoding::kPng, png), {});
    ASSERT_TRUE(decoded.ok()) << LayoutName(layout) << ": " << decoded.status().ToString();
    EXPECT_EQ(MatBytes(*decoded), MatBytes(FormerOpenCvDecode(png))) << LayoutName(layout);
  }
}

TEST(PngDecodeTest, EverySixteenBitValueRoundsAsBefore) {
  std::vector<png_byte> samples(65536 * 2);
  for (int v = 0; v < 65536; ++v) {
    samples[2 * v] = png_byte(v >> 8);
    samples[2 * v + 1] = png_byte(v);
  }
  std::vector<png_bytep> rows(256);
  for (int y = 0; y < 256; ++y) rows[y] = samples.data() + y * 512;
  PngLayout gray16;
  gray16.bit_depth = 16;
  gray16.color_type = PNG_COLOR_TYPE_GRAY;
  std::string png;
  ASSERT_TRUE(
      WritePngWithLibpng(&png, 256, 256, gray16, nullptr, 0, nullptr, nullptr, rows.data()));
  StatusOr<cv::Mat> decoded = DecodeRgb(Encoded(ImageEncoding::kPng, png), {});
  ASSERT_TRUE(decoded.ok()) << decoded.status().ToString();
  EXPECT_EQ(MatBytes(*decoded), MatBytes(FormerOpenCvDecode(png)));
  EXPECT_EQ(decoded->at<cv::Vec3b>(0, 128)[0], 0);      // 128 / 257 = 0.498
  EXPECT_EQ(decoded->at<cv::Vec3b>(0, 129)[0], 1);      // 129 / 257 = 0.502
  EXPECT_EQ(decoded->at<cv::Vec3b>(255, 255)[0], 255);  // 65535
}

// Damaged files are accepted or refused as before, and decode to the same pixels when
// accepted.
TEST(PngDecodeTest, MutatedFilesAreJudgedAsBefore) {
  std::mt19937 rng(5);
  int accepted = 0;
  int refused = 0;
  unsigned seed = 1;
  for (const PngLayout& layout : AllPngLayouts()) {
    const std::string png = RandomPng(layout, 23, 11, seed++);
    for (int i = 0; i < 40; ++i) {
      std::string bytes = png;
      const int flips = 1 + static_cast<int>(rng() % 4);
      for (int f = 0; f < flips; ++f) bytes[33 + rng() % (bytes.size() - 33)] = char(rng());
      if (rng() % 3 == 0) bytes.resize(33 + rng() % (bytes.size() - 33));
      cv::Mat before;
      CaptureStderr([&] { before = FormerOpenCvDecode(bytes); });
      StatusOr<cv::Mat> now = DecodeRgb(Encoded(ImageEncoding::kPng, bytes), {});
      ASSERT_EQ(now.ok(), !before.empty()) << LayoutName(layout) << ", mutation " << i;
      if (now.ok()) {
        ++accepted;
        ASSERT_EQ(MatBytes(*now), MatBytes(before)) << LayoutName(layout) << ", mutation " << i;
      } else {
        ++refused;
      }
    }
  }
  EXPECT_GT(accepted, 0);
  EXPECT_GT(refused, 0);
}

// ---- JPEG errors and warnings stay out of stderr (issue item 14) -------------------------------

// JPEG frames were decoded like this: ProbeImageSize, the default limits, the EOI check,
// cv::imdecode (IMREAD_UNCHANGED) and a conversion of its gray or BGR result to RGB. It prints
// libjpeg's first warning of each decode to stderr: the callers capture it. Empty when refused.
cv::Mat FormerOpenCvJpegDecode(const std::string& jpeg) {
  StatusOr<ImageSize> size = ProbeImageSize(Bytes(jpeg), jpeg.size(), ImageEncoding::kJpeg);
  const DecodeLimits limits;
  if (!size.ok() || size->width == 0 || size->height == 0 || size->width > limits.max_side ||
      size->height > limits.max_side || uint64_t{size->width} * size->height > limits.max_pixels) {
    return cv::Mat();
  }
  size_t end = jpeg.size();
  while (end > 0 && jpeg[end - 1] == '\0') --end;
  if (end < 4 || jpeg.compare(end - 2, 2, "\xFF\xD9") != 0) return cv::Mat();
  cv::Mat decoded;
  try {
    const cv::Mat buffer(1, static_cast<int>(jpeg.size()), CV_8U, const_cast<char*>(jpeg.data()));
    decoded = cv::imdecode(buffer, cv::IMREAD_UNCHANGED);
  } catch (const std::exception&) {
    return cv::Mat();
  }
  if (decoded.empty() || uint32_t(decoded.cols) != size->width ||
      uint32_t(decoded.rows) != size->height) {
    return cv::Mat();
  }
  EXPECT_EQ(decoded.depth(), CV_8U);
  cv::Mat rgb;
  cv::cvtColor(decoded, rgb, decoded.channels() == 1 ? cv::COLOR_GRAY2RGB : cv::COLOR_BGR2RGB);
  return rgb;
}

enum class JpegColor { kGray, kYcc, kRgb, kCmyk, kYcck };

struct JpegLayout {
  JpegColor color = JpegColor::kYcc;
  int h = 2;  // sampling factors of the first component and of YCCK's K (the others: 1x1)
  int v = 2;
  int quality = 75;
  bool progressive = false;
  bool optimize = false;    // Huffman tables fitted to the image instead of the standard ones
  bool arithmetic = false;  // arithmetic instead of Huffman coding
  int restart_rows = 0;     // a restart marker every this many MCU rows
};

std::string LayoutName(const JpegLayout& layout) {
  static const char* const kColors[] = {"gray", "YCbCr", "RGB", "CMYK", "YCCK"};
  return std::string(kColors[static_cast<int>(layout.color)]) + " " + std::to_string(layout.h) +
         "x" + std::to_string(layout.v) + " q" + std::to_string(layout.quality) +
         (layout.progressive ? ", progressive" : "") + (layout.optimize ? ", optimized" : "") +
         (layout.arithmetic ? ", arithmetic" : "") +
         (layout.restart_rows > 0 ? ", restart " + std::to_string(layout.restart_rows) : "");
}

int InputComponents(JpegColor color) {
  return color == JpegColor::kGray                                ? 1
         : color == JpegColor::kCmyk || color == JpegColor::kYcck ? 4
                                                                  : 3;
}

struct JpegWriter {
  struct Errors {
    jpeg_error_mgr pub;  // first: libjpeg hands back a pointer to it
    std::jmp_buf jump;
  } errors;
  jpeg_compress_struct cinfo{};
  unsigned char* buffer = nullptr;  // jpeg_mem_dest's, malloc'ed
  unsigned long size = 0;
};

[[noreturn]] void JpegWriterError(j_common_ptr cinfo) {
  std::longjmp(reinterpret_cast<JpegWriter::Errors*>(cinfo->err)->jump, 1);
}

// libjpeg's writer. `samples` holds height rows of width * InputComponents pixels (gray, RGB or
// CMYK). Only pointers live in this frame: libjpeg errors longjmp here.
bool WriteJpegWithLibjpeg(JpegWriter* w, int width, int height, const JpegLayout& layout,
                          const uint8_t* samples) {
  w->cinfo.err = jpeg_std_error(&w->errors.pub);
  w->errors.pub.error_exit = JpegWriterError;
  if (setjmp(w->errors.jump) != 0) return false;
  jpeg_create_compress(&w->cinfo);
  jpeg_mem_dest(&w->cinfo, &w->buffer, &w->size);
  w->cinfo.image_width = width;
  w->cinfo.image_height = height;
  w->cinfo.input_components = InputComponents(layout.color);
  w->cinfo.in_color_space = w->cinfo.input_components == 1   ? JCS_GRAYSCALE
                            : w->cinfo.input_components == 4 ? JCS_CMYK
                                                             : JCS_RGB;
  jpeg_set_defaults(&w->cinfo);
  static const J_COLOR_SPACE kStored[] = {JCS_GRAYSCALE, JCS_YCbCr, JCS_RGB, JCS_CMYK, JCS_YCCK};
  jpeg_set_colorspace(&w->cinfo, kStored[static_cast<int>(layout.color)]);
  jpeg_set_quality(&w->cinfo, layout.quality, TRUE);
  for (int c = 0; c < w->cinfo.num_components; ++c) {
    const bool subsampled = c == 0 || (layout.color == JpegColor::kYcck && c == 3);
    w->cinfo.comp_info[c].h_samp_factor = subsampled ? layout.h : 1;
    w->cinfo.comp_info[c].v_samp_factor = subsampled ? layout.v : 1;
  }
  if (layout.progressive) jpeg_simple_progression(&w->cinfo);
  w->cinfo.optimize_coding = layout.optimize ? TRUE : FALSE;
  w->cinfo.arith_code = layout.arithmetic ? TRUE : FALSE;
  w->cinfo.restart_in_rows = layout.restart_rows;
  jpeg_start_compress(&w->cinfo, TRUE);
  const size_t row_bytes = size_t(width) * w->cinfo.input_components;
  while (w->cinfo.next_scanline < w->cinfo.image_height) {
    JSAMPROW row = const_cast<uint8_t*>(samples + w->cinfo.next_scanline * row_bytes);
    jpeg_write_scanlines(&w->cinfo, &row, 1);
  }
  jpeg_finish_compress(&w->cinfo);
  return true;
}

std::string EncodeJpeg(const JpegLayout& layout, int width, int height,
                       const std::vector<uint8_t>& samples) {
  JpegWriter writer;
  const bool written = WriteJpegWithLibjpeg(&writer, width, height, layout, samples.data());
  jpeg_destroy_compress(&writer.cinfo);
  std::string jpeg;
  if (writer.buffer != nullptr) jpeg.assign(reinterpret_cast<char*>(writer.buffer), writer.size);
  std::free(writer.buffer);
  EXPECT_TRUE(written) << LayoutName(layout);
  return written ? jpeg : std::string();
}

// The top half smooth (gradients), the bottom half noise: both ends of what the IDCT, the
// upsampling and the clamping see.
std::string RandomJpeg(const JpegLayout& layout, int width, int height, unsigned seed) {
  std::mt19937 rng(seed);
  const int components = InputComponents(layout.color);
  std::vector<uint8_t> samples(size_t(width) * height * components);
  for (int y = 0; y < height; ++y) {
    for (int x = 0; x < width; ++x) {
      for (int c = 0; c < components; ++c) {
        samples[(size_t(y) * width + x) * components + c] =
            y < height / 2 ? uint8_t((x * 255 / width + y * 97 / height + 60 * c) & 0xFF)
                           : uint8_t(rng());
      }
    }
  }
  return EncodeJpeg(layout, width, height, samples);
}

// Offset of the first byte of entropy-coded data (after the first SOS segment).
size_t JpegScanStart(const std::string& jpeg) {
  const size_t sos = jpeg.find("\xFF\xDA");
  if (sos == std::string::npos) return std::string::npos;
  return sos + 2 + ((uint8_t(jpeg[sos + 2]) << 8) | uint8_t(jpeg[sos + 3]));
}

TEST(JpegErrorsTest, CorruptAndTruncatedJpegsWriteNothingToStderr) {
  const std::string jpeg = SmallJpeg();  // 64x64 noise, baseline 4:2:0
  const size_t scan = JpegScanStart(jpeg);
  ASSERT_NE(scan, std::string::npos);
  const size_t eoi = jpeg.size() - 2;
  std::string corrupt = jpeg;  // bytes in the middle of the scan changed, no marker made
  for (size_t i = scan + 200; i < scan + 260; ++i) {
    corrupt[i] = char(uint8_t(corrupt[i]) ^ 0x5A);
    if (uint8_t(corrupt[i]) == 0xFF) corrupt[i] = '\x7F';
  }
  JpegLayout restarts;
  restarts.restart_rows = 1;
  std::string bad_rst = RandomJpeg(restarts, 64, 64, 3);  // RST1 renamed RST5
  const size_t rst1 = bad_rst.find("\xFF\xD1", JpegScanStart(bad_rst));
  ASSERT_NE(rst1, std::string::npos);
  bad_rst[rst1 + 1] = '\xD5';
  const size_t sof = jpeg.find("\xFF\xC0");
  const struct {
    const char* name;
    std::string bytes;
    bool warned_before;  // cv::imdecode printed a "Corrupt JPEG data" warning
    std::string reason;  // the message's end; empty: the image decodes
  } cases[] = {
      {"truncated in the scan, EOI kept", jpeg.substr(0, scan + (eoi - scan) / 2) + "\xFF\xD9",
       true, ""},
      {"scan without entropy data", jpeg.substr(0, scan) + "\xFF\xD9", true, ""},
      {"corrupt entropy data", corrupt, true, ""},
      {"restart marker out of sequence", bad_rst, true, ""},
      {"stray bytes before EOI", jpeg.substr(0, eoi) + "junk" + jpeg.substr(eoi), true, ""},
      {"truncated, no EOI", jpeg.substr(0, scan + 100), false,
       "no EOI marker at the end of " + std::to_string(scan + 100) + " bytes, data truncated"},
      {"header only", jpeg.substr(0, jpeg.find("\xFF\xDA")) + "\xFF\xD9", false,
       "Invalid JPEG file structure: missing SOS marker"},
      {"unknown marker after SOF",  // SOF0 with 3 components: 19 bytes
       jpeg.substr(0, sof + 19) + std::string("\xFF\x02\x00\x04zz", 6) + jpeg.substr(sof + 19),
       false, "Unsupported marker type 0x02"},
      {"segment running past the end", jpeg.substr(0, sof + 19) + "\xFF\xFE\x7F\xFF" + "\xFF\xD9",
       false, "unexpected end of data"},
  };
  for (const auto& c : cases) {
    cv::Mat before;
    const std::string warned = CaptureStderr([&] { before = FormerOpenCvJpegDecode(c.bytes); });
    EXPECT_EQ(warned.find("Corrupt JPEG data") != std::string::npos, c.warned_before)
        << c.name << ": " << warned;
    StatusOr<cv::Mat> now = cv::Mat();
    const std::string err =
        CaptureStderr([&] { now = DecodeRgb(Encoded(ImageEncoding::kJpeg, c.bytes), {}); });
    EXPECT_EQ(err, "") << c.name;
    ASSERT_EQ(now.ok(), !before.empty()) << c.name << ": " << now.status().ToString();
    if (now.ok()) {
      EXPECT_EQ(c.reason, "") << c.name;
      EXPECT_EQ(MatBytes(*now), MatBytes(before)) << c.name;
      continue;
    }
    ASSERT_NE(c.reason, "") << c.name << ": " << now.status().ToString();
    EXPECT_EQ(now.status().code(), StatusCode::kInvalidArgument);
    const std::string message = now.status().message();
    EXPECT_EQ(message.rfind("jpeg: ", 0), 0u) << c.name << ": " << message;
    EXPECT_TRUE(message.size() >= c.reason.size() &&
                message.compare(message.size() - c.reason.size(), c.reason.size(), c.reason) == 0)
        << c.name << ": " << message;
  }
}

TEST(JpegErrorsTest, AScanEndingEarlyDecodesWithTheRestGray) {
  const std::string jpeg = SmallJpeg();
  const size_t scan = JpegScanStart(jpeg);
  const std::string cut = jpeg.substr(0, scan + (jpeg.size() - 2 - scan) / 2) + "\xFF\xD9";
  StatusOr<cv::Mat> decoded = cv::Mat();
  EXPECT_EQ(CaptureStderr([&] { decoded = DecodeRgb(Encoded(ImageEncoding::kJpeg, cut), {}); }),
            "");
  ASSERT_TRUE(decoded.ok()) << decoded.status().ToString();
  // The last MCU row (16 lines) lies after the cut: zero coefficients, so gray. Its first lines
  // also take the chroma of the row above (fancy upsampling).
  const cv::Mat last_rows = (*decoded)(cv::Rect(0, 56, 64, 8));
  EXPECT_EQ(cv::countNonZero(last_rows.reshape(1) != 128), 0);
}

// Whether the FF of the final FF D9 lies inside the last SOS header, so that the data ends
// inside the scan although it ends with FF D9.
bool EoiInsideSosHeader(const std::string& jpeg) {
  size_t end = jpeg.size();
  while (end > 0 && jpeg[end - 1] == '\0') --end;
  if (end < 8) return false;
  const size_t sos = jpeg.rfind("\xFF\xDA", end - 3);
  if (sos == std::string::npos || sos + 4 > end) return false;
  return end - 2 < sos + 2 + ((uint8_t(jpeg[sos + 2]) << 8) | uint8_t(jpeg[sos + 3]));
}

// The one outcome that differs from cv::imdecode. When the data ends inside the scan (the SOS
// header takes the FF of the final FF D9, so the EOI check passes), jpeg_read_scanlines returns
// no row; OpenCV ignored that and returned its row buffer, which libjpeg never wrote:
// uninitialised heap memory (valgrind: "uninitialised value was created by a heap allocation" in
// libjpeg under cv::imdecode). Refused here.
TEST(JpegErrorsTest, DataEndingInsideTheScanIsRefused) {
  const std::string jpeg = SmallJpeg();
  const size_t scan = JpegScanStart(jpeg);
  const std::string cases[] = {
      jpeg.substr(0, scan - 1) + "\xFF\xD9",  // Ah/Al (the SOS header's last byte) is the FF
      jpeg.substr(0, scan - 2) + "\xFF\xD9",  // the header ends at the end of the data
  };
  for (const std::string& bytes : cases) {
    ASSERT_TRUE(EoiInsideSosHeader(bytes));
    StatusOr<cv::Mat> decoded = cv::Mat();
    EXPECT_EQ(CaptureStderr([&] { decoded = DecodeRgb(Encoded(ImageEncoding::kJpeg, bytes), {}); }),
              "");
    ASSERT_FALSE(decoded.ok());
    EXPECT_EQ(decoded.status().code(), StatusCode::kInvalidArgument);
    EXPECT_EQ(decoded.status().message(), "jpeg: decode failed, corrupt or truncated data (" +
                                              std::to_string(bytes.size()) +
                                              " bytes): unexpected end of data");
  }
}

// ---- JPEG decoding is what cv::imdecode gave --------------------------------------------------

// Every color space libjpeg stores x sampling factors of the first component (4:4:4, 4:2:2,
// 4:2:0, 4:4:0, 4:1:1 for YCbCr; the first three for the others) x 5 codings (baseline,
// progressive, optimized Huffman with restarts, arithmetic, progressive arithmetic) x 3
// qualities: (5 + 4 x 3) x 5 x 3 = 255.
std::vector<JpegLayout> AllJpegLayouts() {
  std::vector<JpegLayout> layouts;
  const std::pair<int, int> factors[] = {{1, 1}, {2, 1}, {2, 2}, {1, 2}, {4, 1}};
  for (JpegColor color :
       {JpegColor::kGray, JpegColor::kYcc, JpegColor::kRgb, JpegColor::kCmyk, JpegColor::kYcck}) {
    for (const auto& [h, v] : factors) {
      if (color != JpegColor::kYcc && h * v > 2) continue;
      for (int coding = 0; coding < 5; ++coding) {
        for (int quality : {5, 75, 100}) {
          JpegLayout layout;
          layout.color = color;
          layout.h = h;
          layout.v = v;
          layout.quality = quality;
          layout.progressive = coding == 1 || coding == 4;
          layout.optimize = coding == 2;
          layout.arithmetic = coding == 3 || coding == 4;
          layout.restart_rows = coding == 2 ? 1 : 0;
          layouts.push_back(layout);
        }
      }
    }
  }
  return layouts;
}

TEST(JpegDecodeTest, MatchesTheFormerOpenCvDecodeForEveryLayout) {
  const std::vector<JpegLayout> layouts = AllJpegLayouts();
  ASSERT_EQ(layouts.size(), 255u);
  unsigned seed = 1;
  for (const JpegLayout& layout : layouts) {
    for (const auto& [width, height] : {std::pair{37, 19}, std::pair{1, 1}, std::pair{84, 84}}) {
      const std::string jpeg = RandomJpeg(layout, width, height, seed++);
      cv::Mat before;
      const std::string warned = CaptureStderr([&] { before = FormerOpenCvJpegDecode(jpeg); });
      EXPECT_EQ(warned, "") << LayoutName(layout);  // valid files: no warning before either
      ASSERT_FALSE(before.empty()) << LayoutName(layout);
      StatusOr<cv::Mat> decoded = DecodeRgb(Encoded(ImageEncoding::kJpeg, jpeg), {});
      ASSERT_TRUE(decoded.ok()) << LayoutName(layout) << ": " << decoded.status().ToString();
      EXPECT_EQ(MatBytes(*decoded), MatBytes(before))
          << LayoutName(layout) << ", " << width << "x" << height;
    }
  }
}

TEST(JpegDecodeTest, OpenCvEncodedFramesMatchTheFormerDecode) {
  for (const cv::Mat& rgb : {Pattern(84, 84), Smooth(400, 400), Pattern(101, 67)}) {
    for (int quality : {10, 50, 75, 90, 95, 100}) {
      for (int progressive : {0, 1}) {
        const std::string jpeg = EncodeRgbWithCv(
            rgb, ".jpg",
            {cv::IMWRITE_JPEG_QUALITY, quality, cv::IMWRITE_JPEG_PROGRESSIVE, progressive});
        StatusOr<cv::Mat> decoded = DecodeRgb(Encoded(ImageEncoding::kJpeg, jpeg), {});
        ASSERT_TRUE(decoded.ok()) << decoded.status().ToString();
        EXPECT_EQ(MatBytes(*decoded), MatBytes(FormerOpenCvJpegDecode(jpeg)))
            << rgb.cols << "x" << rgb.rows << " q" << quality << " progressive " << progressive;
      }
    }
  }
}

// imdecode applies EXIF orientation only without IMREAD_UNCHANGED: the frames were never turned.
TEST(JpegDecodeTest, ExifOrientationIsNotApplied) {
  const std::string jpeg = EncodeRgbWithCv(Pattern(16, 8), ".jpg");
  // APP1 "Exif": a little-endian TIFF header and one IFD entry, orientation (0x0112) = 6.
  const std::string exif = std::string("Exif\0\0II*\0\x08\0\0\0\x01\0", 16) +
                           std::string("\x12\x01\x03\0\x01\0\0\0\x06\0\0\0\0\0\0\0", 16);
  const std::string rotated =
      jpeg.substr(0, 2) + "\xFF\xE1" + char(0) + char(exif.size() + 2) + exif + jpeg.substr(2);
  cv::Mat turned;
  const cv::Mat buffer(1, int(rotated.size()), CV_8U, const_cast<char*>(rotated.data()));
  turned = cv::imdecode(buffer, cv::IMREAD_COLOR);
  ASSERT_EQ(turned.size(), cv::Size(8, 16));  // the marker is understood: IMREAD_COLOR turns it
  StatusOr<cv::Mat> decoded = DecodeRgb(Encoded(ImageEncoding::kJpeg, rotated), {});
  ASSERT_TRUE(decoded.ok()) << decoded.status().ToString();
  EXPECT_EQ(decoded->size(), cv::Size(16, 8));
  EXPECT_EQ(MatBytes(*decoded), MatBytes(FormerOpenCvJpegDecode(rotated)));
  StatusOr<cv::Mat> plain = DecodeRgb(Encoded(ImageEncoding::kJpeg, jpeg), {});
  ASSERT_TRUE(plain.ok());
  EXPECT_EQ(MatBytes(*decoded), MatBytes(*plain));
}

// Motion-JPEG frames leave out the Huffman tables; libjpeg-turbo supplies the standard ones,
// which are those OpenCV's encoder wrote.
TEST(JpegDecodeTest, FramesWithoutHuffmanTablesDecodeAsBefore) {
  const std::string jpeg = EncodeRgbWithCv(Pattern(48, 32), ".jpg");
  std::string stripped = jpeg;
  for (size_t pos; (pos = stripped.find("\xFF\xC4")) < JpegScanStart(stripped);) {
    stripped.erase(pos, 2 + ((uint8_t(stripped[pos + 2]) << 8) | uint8_t(stripped[pos + 3])));
  }
  ASSERT_EQ(stripped.find("\xFF\xC4"), std::string::npos);
  StatusOr<cv::Mat> decoded = DecodeRgb(Encoded(ImageEncoding::kJpeg, stripped), {});
  ASSERT_TRUE(decoded.ok()) << decoded.status().ToString();
  EXPECT_EQ(MatBytes(*decoded), MatBytes(FormerOpenCvJpegDecode(stripped)));
  StatusOr<cv::Mat> with_tables = DecodeRgb(Encoded(ImageEncoding::kJpeg, jpeg), {});
  ASSERT_TRUE(with_tables.ok());
  EXPECT_EQ(MatBytes(*decoded), MatBytes(*with_tables));
}

// Damaged files are accepted or refused as before, decode to the same pixels when accepted, and
// print nothing.
TEST(JpegDecodeTest, MutatedFilesAreJudgedAsBefore) {
  std::mt19937 rng(5);
  int accepted = 0;
  int refused = 0;
  int warned = 0;
  int unwritten_before = 0;
  unsigned seed = 1;
  const std::vector<JpegLayout> layouts = AllJpegLayouts();
  for (size_t l = 0; l < layouts.size(); l += 3) {
    const JpegLayout& layout = layouts[l];
    const std::string jpeg = RandomJpeg(layout, 29, 21, seed++);
    for (int i = 0; i < 30; ++i) {
      std::string bytes = jpeg;
      const int flips = 1 + static_cast<int>(rng() % 4);
      for (int f = 0; f < flips; ++f) bytes[2 + rng() % (bytes.size() - 4)] = char(rng());
      if (rng() % 3 == 0) {  // truncated, with the EOI put back most of the time
        bytes.resize(2 + rng() % (bytes.size() - 2));
        if (rng() % 4 != 0) bytes += "\xFF\xD9";
      }
      cv::Mat before;
      if (!CaptureStderr([&] { before = FormerOpenCvJpegDecode(bytes); }).empty()) ++warned;
      StatusOr<cv::Mat> now = cv::Mat();
      EXPECT_EQ(CaptureStderr([&] { now = DecodeRgb(Encoded(ImageEncoding::kJpeg, bytes), {}); }),
                "")
          << LayoutName(layout) << ", mutation " << i;
      if (!now.ok() && !before.empty() && EoiInsideSosHeader(bytes)) {
        ++unwritten_before;  // see DataEndingInsideTheScanIsRefused
        EXPECT_NE(now.status().message().find("unexpected end of data"), std::string::npos);
        continue;
      }
      ASSERT_EQ(now.ok(), !before.empty())
          << LayoutName(layout) << ", mutation " << i << ": " << now.status().ToString();
      if (now.ok()) {
        ++accepted;
        ASSERT_EQ(MatBytes(*now), MatBytes(before)) << LayoutName(layout) << ", mutation " << i;
      } else {
        ++refused;
        EXPECT_EQ(now.status().code(), StatusCode::kInvalidArgument);
      }
    }
  }
  EXPECT_GT(accepted, 0);
  EXPECT_GT(refused, 0);
  EXPECT_GT(warned, 0);  // the damage reached libjpeg's warnings, which cv::imdecode printed
  EXPECT_LT(unwritten_before, accepted / 10);
}

// ---- real data -------------------------------------------------------------------------------

TEST(RealFileTest, CartPoleFrameDecodes) {
  const std::string path = AR3L_SHARED_DIR "/datasets/vlm-pairs/CartPole-v1/1/00.png";
  std::ifstream in(path, std::ios::binary);
  if (!in) GTEST_SKIP() << "shared dataset not available at " << path;
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  StatusOr<cv::Mat> rgb = DecodeRgb(Encoded(ImageEncoding::kPng, bytes), {});
  ASSERT_TRUE(rgb.ok()) << rgb.status().ToString();
  EXPECT_EQ(rgb->cols, 200);
  EXPECT_EQ(rgb->rows, 200);
  EXPECT_EQ(rgb->type(), CV_8UC3);
  std::vector<float> chw(3 * 84 * 84, kSentinel);
  ASSERT_TRUE(
      PrepareFrame(Encoded(ImageEncoding::kPng, bytes, 200, 200), {}, 84, 84, chw.data()).ok());
  for (float v : chw) ASSERT_TRUE(v >= 0.0f && v <= 1.0f) << v;
}

// The shared dataset has no JPEG: its PNG frames (real renders), encoded as JPEG the ways the
// clients and the labeler do (OpenCV, 4:2:0) and a few others, decode as before. Every 100th
// frame (two per task: the 720x720 ones are slow to encode); AR3L_ALL_DATASET_FRAMES=1 takes all
// 1600.
TEST(RealFileTest, DatasetFramesAsJpegDecodeAsBefore) {
  const std::filesystem::path root = AR3L_SHARED_DIR "/datasets/vlm-pairs";
  if (!std::filesystem::is_directory(root))
    GTEST_SKIP() << "shared dataset not available at " << root;
  std::vector<std::filesystem::path> frames;
  for (const auto& entry : std::filesystem::recursive_directory_iterator(root)) {
    if (entry.path().extension() == ".png") frames.push_back(entry.path());
  }
  std::sort(frames.begin(), frames.end());
  ASSERT_FALSE(frames.empty());
  const size_t step = std::getenv("AR3L_ALL_DATASET_FRAMES") != nullptr ? 1 : 100;
  JpegLayout ycc444;
  ycc444.h = ycc444.v = 1;
  ycc444.quality = 95;
  JpegLayout ycc422_progressive;
  ycc422_progressive.v = 1;
  ycc422_progressive.quality = 90;
  ycc422_progressive.progressive = true;
  JpegLayout gray;
  gray.color = JpegColor::kGray;
  gray.h = gray.v = 1;
  size_t compared = 0;
  for (size_t i = 0; i < frames.size(); i += step) {
    std::ifstream in(frames[i], std::ios::binary);
    const std::string png((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    StatusOr<cv::Mat> rgb = DecodeRgb(Encoded(ImageEncoding::kPng, png), {});
    ASSERT_TRUE(rgb.ok()) << frames[i] << ": " << rgb.status().ToString();
    const std::vector<uint8_t> pixels = MatBytes(*rgb);
    cv::Mat luma;
    cv::cvtColor(*rgb, luma, cv::COLOR_RGB2GRAY);
    const std::string jpegs[] = {
        EncodeRgbWithCv(*rgb, ".jpg", {cv::IMWRITE_JPEG_QUALITY, 75}),
        EncodeRgbWithCv(*rgb, ".jpg"),  // OpenCV's default, 95
        EncodeJpeg(ycc444, rgb->cols, rgb->rows, pixels),
        EncodeJpeg(ycc422_progressive, rgb->cols, rgb->rows, pixels),
        EncodeJpeg(gray, rgb->cols, rgb->rows, MatBytes(luma)),
    };
    for (const std::string& jpeg : jpegs) {
      StatusOr<cv::Mat> decoded = DecodeRgb(Encoded(ImageEncoding::kJpeg, jpeg), {});
      ASSERT_TRUE(decoded.ok()) << frames[i] << ": " << decoded.status().ToString();
      ASSERT_EQ(MatBytes(*decoded), MatBytes(FormerOpenCvJpegDecode(jpeg))) << frames[i];
      ++compared;
    }
  }
  EXPECT_GE(compared, 5 * frames.size() / step);
}

// ---- frames kept as RGB8 for a later batch conversion -----------------------------------------

// PrepareFrameRgb then HwcToChwFloat must give PrepareFrame's floats bit for bit.
std::vector<float> ViaRgb(const ImageView& image, int width, int height,
                          std::vector<uint8_t>& scratch) {
  scratch.assign(size_t(3) * width * height, 0);
  StatusOr<const uint8_t*> rgb = PrepareFrameRgb(image, {}, width, height, scratch.data());
  EXPECT_TRUE(rgb.ok()) << rgb.status().ToString();
  std::vector<float> chw(size_t(3) * width * height, kSentinel);
  if (rgb.ok()) HwcToChwFloat(*rgb, width, height, chw.data());
  return chw;
}

std::vector<float> ViaFloat(const ImageView& image, int width, int height) {
  std::vector<float> chw(size_t(3) * width * height, kSentinel);
  EXPECT_TRUE(PrepareFrame(image, {}, width, height, chw.data()).ok());
  return chw;
}

TEST(PrepareFrameRgbTest, RawFrameAtTheModelSizeIsNotCopied) {
  const std::vector<uint8_t> bytes = MatBytes(Pattern(84, 84));
  const ImageView view = Raw(bytes, 84, 84);
  EXPECT_TRUE(IsRawAtSize(view, 84, 84));
  StatusOr<const uint8_t*> rgb = PrepareFrameRgb(view, {}, 84, 84, /*scratch=*/nullptr);
  ASSERT_TRUE(rgb.ok()) << rgb.status().ToString();
  EXPECT_EQ(*rgb, bytes.data());
  std::vector<float> chw(3 * 84 * 84, kSentinel);
  HwcToChwFloat(*rgb, 84, 84, chw.data());
  EXPECT_EQ(chw, ViaFloat(view, 84, 84));
}

TEST(PrepareFrameRgbTest, ResizedAndDecodedFramesMatchPrepareFrame) {
  std::vector<uint8_t> scratch;
  const cv::Mat wide = Pattern(160, 120);
  const std::vector<uint8_t> raw = MatBytes(wide);
  EXPECT_FALSE(IsRawAtSize(Raw(raw, 160, 120), 64, 48));
  EXPECT_EQ(ViaRgb(Raw(raw, 160, 120), 64, 48, scratch), ViaFloat(Raw(raw, 160, 120), 64, 48));
  const std::string png = EncodeRgbWithCv(Pattern(200, 100), ".png");
  const ImageView encoded = Encoded(ImageEncoding::kPng, png);
  EXPECT_FALSE(IsRawAtSize(encoded, 200, 100));
  EXPECT_EQ(ViaRgb(encoded, 84, 84, scratch), ViaFloat(encoded, 84, 84));
  EXPECT_EQ(ViaRgb(encoded, 200, 100, scratch), ViaFloat(encoded, 200, 100));  // no resize
  EXPECT_EQ(ViaRgb(encoded, 300, 150, scratch), ViaFloat(encoded, 300, 150));  // enlarged
}

TEST(PrepareFrameRgbTest, ErrorsAreThoseOfPrepareFrameAndLeaveScratchAlone) {
  const std::vector<uint8_t> bytes(84 * 84 * 3 - 1, 7);
  std::vector<uint8_t> scratch(84 * 84 * 3, 0xAB);
  StatusOr<const uint8_t*> rgb = PrepareFrameRgb(Raw(bytes, 84, 84), {}, 84, 84, scratch.data());
  ASSERT_FALSE(rgb.ok());
  std::vector<float> chw(3 * 84 * 84);
  const Status via_float = PrepareFrame(Raw(bytes, 84, 84), {}, 84, 84, chw.data());
  EXPECT_EQ(rgb.status().code(), via_float.code());
  EXPECT_EQ(rgb.status().message(), via_float.message());
  const std::string garbage = "\x89PNG not really";
  EXPECT_FALSE(
      PrepareFrameRgb(Encoded(ImageEncoding::kPng, garbage), {}, 84, 84, scratch.data()).ok());
  for (uint8_t v : scratch) ASSERT_EQ(v, 0xAB);
  const std::vector<uint8_t> other = MatBytes(Pattern(10, 10));
  StatusOr<const uint8_t*> no_scratch = PrepareFrameRgb(Raw(other, 10, 10), {}, 84, 84, nullptr);
  ASSERT_FALSE(no_scratch.ok());
  EXPECT_EQ(no_scratch.status().code(), StatusCode::kInvalidArgument);
  EXPECT_FALSE(PrepareFrameRgb(Raw(other, 10, 10), {}, 0, 84, scratch.data()).ok());
}

}  // namespace
}  // namespace ar3l

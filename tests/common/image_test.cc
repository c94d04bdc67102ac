#include "services/common/image.h"

#include <gtest/gtest.h>
#include <png.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <csetjmp>
#include <cstdint>
#include <cstdio>
#include <cstring>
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

#include "common/codec.h"

#include <gtest/gtest.h>

#include <random>
#include <string>

namespace ar3l {
namespace {

// The error of Base64Decode(text), or "" if it decoded.
std::string DecodeError(const std::string& text) {
  const StatusOr<std::string> decoded = Base64Decode(text);
  return decoded.ok() ? "" : decoded.status().message();
}

TEST(Base64Test, EncodesRfc4648Vectors) {
  EXPECT_EQ(Base64Encode(""), "");
  EXPECT_EQ(Base64Encode("f"), "Zg==");
  EXPECT_EQ(Base64Encode("fo"), "Zm8=");
  EXPECT_EQ(Base64Encode("foo"), "Zm9v");
  EXPECT_EQ(Base64Encode("foob"), "Zm9vYg==");
  EXPECT_EQ(Base64Encode("fooba"), "Zm9vYmE=");
  EXPECT_EQ(Base64Encode("foobar"), "Zm9vYmFy");
  EXPECT_EQ(Base64Encode(std::string("\xff\xfe\x00", 3)), "//4A");
}

TEST(Base64Test, DecodesPaddedUnpaddedAndWhitespace) {
  EXPECT_EQ(*Base64Decode(""), "");
  EXPECT_EQ(*Base64Decode("Zg=="), "f");
  EXPECT_EQ(*Base64Decode("Zm8="), "fo");
  EXPECT_EQ(*Base64Decode("Zm9vYmFy"), "foobar");
  EXPECT_EQ(*Base64Decode("Zg"), "f");  // padding is optional
  EXPECT_EQ(*Base64Decode("Zm8"), "fo");
  EXPECT_EQ(*Base64Decode(" Zm9v\r\nYm\tE= \n"), "fooba");  // whitespace anywhere is skipped
  EXPECT_EQ(*Base64Decode("Zg= ="), "f");
  EXPECT_EQ(*Base64Decode("Zh=="), "f");  // non-zero trailing bits are ignored
  EXPECT_EQ(*Base64Decode("//4A"), std::string("\xff\xfe\x00", 3));
  EXPECT_EQ(*Base64Decode("   "), "");
}

TEST(Base64Test, ExactErrors) {
  EXPECT_EQ(DecodeError("Zm9v!"), "base64: invalid character");
  EXPECT_EQ(DecodeError("Zm-v"), "base64: invalid character");
  EXPECT_EQ(DecodeError("Zm_v"), "base64: invalid character");
  EXPECT_EQ(DecodeError(std::string("Zm\0v", 4)), "base64: invalid character");
  EXPECT_EQ(DecodeError("Zm9=v"), "base64: data after padding");
  EXPECT_EQ(DecodeError("Zg==Zg=="), "base64: data after padding");
  EXPECT_EQ(DecodeError("Zg==!"), "base64: data after padding");  // padding is checked first
  EXPECT_EQ(DecodeError("Z"), "base64: bad length or padding");
  EXPECT_EQ(DecodeError("Zm9vY"), "base64: bad length or padding");
  EXPECT_EQ(DecodeError("Zg="), "base64: bad length or padding");
  EXPECT_EQ(DecodeError("Z==="), "base64: bad length or padding");
  EXPECT_EQ(DecodeError("===="), "base64: bad length or padding");
  EXPECT_EQ(DecodeError("Zm9v===="), "base64: bad length or padding");
  EXPECT_EQ(DecodeError("="), "base64: bad length or padding");
  EXPECT_EQ(DecodeError("=="), "base64: bad length or padding");
  EXPECT_EQ(DecodeError("Zm9vYmE=="), "base64: bad length or padding");
}

TEST(Base64Test, RoundTripsEveryLength) {
  std::mt19937 rng(3);
  for (size_t length = 0; length < 300; ++length) {
    std::string bytes(length, '\0');
    for (char& c : bytes) c = static_cast<char>(rng());
    const std::string text = Base64Encode(bytes);
    EXPECT_EQ(text.size(), (length + 2) / 3 * 4);
    const StatusOr<std::string> decoded = Base64Decode(text);
    ASSERT_TRUE(decoded.ok()) << decoded.status().ToString();
    EXPECT_EQ(*decoded, bytes);
  }
}

TEST(Sha256HexTest, KnownVector) {
  EXPECT_EQ(Sha256Hex("abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
}

}  // namespace
}  // namespace ar3l

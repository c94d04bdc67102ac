#include "common/codec.h"

#include <openssl/evp.h>

#include <algorithm>
#include <array>

namespace ar3l {
namespace {

bool IsBase64Symbol(char c) {
  return (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '+' ||
         c == '/';
}

bool IsBase64Whitespace(char c) { return c == ' ' || c == '\n' || c == '\r' || c == '\t'; }

// EVP_EncodeBlock/EVP_DecodeBlock take an int length: larger inputs go in chunks of this many
// input bytes (a multiple of 3 to encode, of 4 to decode, so the chunks join seamlessly).
constexpr size_t kChunk = size_t{3} << 24;

}  // namespace

std::string Base64Encode(std::string_view bytes) {
  std::string out((bytes.size() + 2) / 3 * 4 + 1, '\0');  // + EVP_EncodeBlock's NUL
  size_t written = 0;
  for (size_t i = 0; i < bytes.size(); i += kChunk) {
    const size_t n = std::min(kChunk, bytes.size() - i);
    written += static_cast<size_t>(EVP_EncodeBlock(
        reinterpret_cast<unsigned char*>(out.data() + written),
        reinterpret_cast<const unsigned char*>(bytes.data() + i), static_cast<int>(n)));
  }
  out.resize(written);
  return out;
}

// EVP_DecodeBlock skips whitespace only at the ends, decodes '=' anywhere as zero bits and
// wants whole 4-symbol groups, so a pass first applies our rules (whitespace skipped anywhere,
// padding optional but only at the end and at most "=="); it leaves the symbols, padded.
StatusOr<std::string> Base64Decode(std::string_view text) {
  std::string symbols;
  symbols.reserve(text.size() + 2);
  size_t padding = 0;
  for (const char c : text) {
    if (IsBase64Whitespace(c)) continue;
    if (c == '=') {
      ++padding;
      symbols.push_back(c);
      continue;
    }
    if (padding > 0) return InvalidArgumentError("base64: data after padding");
    if (!IsBase64Symbol(c)) return InvalidArgumentError("base64: invalid character");
    symbols.push_back(c);
  }
  if (padding > 2 || (padding > 0 && symbols.size() % 4 != 0) || symbols.size() % 4 == 1) {
    return InvalidArgumentError("base64: bad length or padding");
  }
  while (symbols.size() % 4 != 0) {  // unpadded input
    symbols.push_back('=');
    ++padding;
  }
  std::string out(symbols.size() / 4 * 3, '\0');
  size_t written = 0;
  for (size_t i = 0; i < symbols.size(); i += kChunk / 3 * 4) {
    const size_t n = std::min(kChunk / 3 * 4, symbols.size() - i);
    const int decoded = EVP_DecodeBlock(reinterpret_cast<unsigned char*>(out.data() + written),
                                        reinterpret_cast<const unsigned char*>(symbols.data() + i),
                                        static_cast<int>(n));
    if (decoded < 0) return InvalidArgumentError("base64: invalid character");  // not reached
    written += static_cast<size_t>(decoded);
  }
  out.resize(written - padding);  // EVP_DecodeBlock decodes each '=' as a zero byte
  return out;
}

std::string Sha256Hex(std::string_view bytes) {
  std::array<unsigned char, EVP_MAX_MD_SIZE> digest{};
  unsigned int length = 0;
  EVP_Digest(bytes.data(), bytes.size(), digest.data(), &length, EVP_sha256(), nullptr);
  static constexpr char kHex[] = "0123456789abcdef";
  std::string hex;
  hex.reserve(length * 2);
  for (unsigned int i = 0; i < length; ++i) {
    hex += kHex[digest[i] >> 4];
    hex += kHex[digest[i] & 15];
  }
  return hex;
}

}  // namespace ar3l

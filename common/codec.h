// Byte encodings shared by the services: standard base64 (RFC 4648, with padding) and
// SHA-256 digests as lower-case hex, over OpenSSL's EVP functions.
#pragma once

#include <string>
#include <string_view>

#include "common/status.h"

namespace ar3l {

std::string Base64Encode(std::string_view bytes);
// INVALID_ARGUMENT for characters outside the alphabet or bad padding; whitespace is skipped.
StatusOr<std::string> Base64Decode(std::string_view text);

std::string Sha256Hex(std::string_view bytes);

}  // namespace ar3l

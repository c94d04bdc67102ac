// The envelope around a checkpoint's payload (the LibTorch archive): 8 bytes of magic
// "AR3LCKP1", the payload's size and its FNV-1a 64 checksum (both little-endian uint64), then
// the payload. Torch-free, so the envelope can be checked (and fuzzed) without LibTorch.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

#include "common/status.h"

namespace ar3l::reward {

inline constexpr char kCheckpointMagic[8] = {'A', 'R', '3', 'L', 'C', 'K', 'P', '1'};
inline constexpr size_t kCheckpointHeaderBytes = sizeof(kCheckpointMagic) + 2 * sizeof(uint64_t);

uint64_t Fnv1a64(const char* data, size_t size);

// Magic, size and checksum in front of `payload`.
std::string WrapCheckpoint(const std::string& payload);

// The payload of an envelope. INVALID_ARGUMENT "checkpoint: ..." for bad magic, a size that
// does not match (truncated or extended) and a checksum mismatch (corrupted).
StatusOr<std::string> UnwrapCheckpoint(const std::string& bytes);

}  // namespace ar3l::reward

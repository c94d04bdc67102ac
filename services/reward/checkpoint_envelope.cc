#include "services/reward/checkpoint_envelope.h"

#include <cstring>

namespace ar3l::reward {

uint64_t Fnv1a64(const char* data, size_t size) {
  uint64_t hash = 1469598103934665603ULL;
  for (size_t i = 0; i < size; ++i) {
    hash ^= static_cast<unsigned char>(data[i]);
    hash *= 1099511628211ULL;
  }
  return hash;
}

std::string WrapCheckpoint(const std::string& payload) {
  std::string bytes(kCheckpointMagic, sizeof(kCheckpointMagic));
  const uint64_t size = payload.size();
  const uint64_t hash = Fnv1a64(payload.data(), payload.size());
  bytes.append(reinterpret_cast<const char*>(&size), sizeof(size));
  bytes.append(reinterpret_cast<const char*>(&hash), sizeof(hash));
  bytes += payload;
  return bytes;
}

StatusOr<std::string> UnwrapCheckpoint(const std::string& bytes) {
  if (bytes.size() < kCheckpointHeaderBytes ||
      std::memcmp(bytes.data(), kCheckpointMagic, sizeof(kCheckpointMagic)) != 0) {
    return InvalidArgumentError("checkpoint: not an AR3L checkpoint (" +
                                std::to_string(bytes.size()) + " bytes, bad magic)");
  }
  uint64_t size = 0, hash = 0;
  std::memcpy(&size, bytes.data() + 8, 8);
  std::memcpy(&hash, bytes.data() + 16, 8);
  if (size != bytes.size() - kCheckpointHeaderBytes) {
    return InvalidArgumentError("checkpoint: payload is " +
                                std::to_string(bytes.size() - kCheckpointHeaderBytes) +
                                " bytes, header says " + std::to_string(size) + " (truncated?)");
  }
  std::string payload = bytes.substr(kCheckpointHeaderBytes);
  if (Fnv1a64(payload.data(), payload.size()) != hash) {
    return InvalidArgumentError("checkpoint: payload checksum mismatch (corrupted)");
  }
  return payload;
}

}  // namespace ar3l::reward

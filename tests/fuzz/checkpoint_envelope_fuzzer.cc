// The checkpoint envelope (services/reward/checkpoint_envelope.cc), which every checkpoint
// passes before LibTorch sees its payload: ImportCheckpoint's data, a stored checkpoint at
// restore.
//
// Input: a first byte picking the mode, then
//   0 <bytes>                  UnwrapCheckpoint(bytes)
//   1 <field> <value:8> <payload>
//                              a valid envelope of the payload with one header field (field
//                              % 3: magic, size, checksum) replaced by value, so the fuzzer
//                              reaches every check without forging FNV-1a
#include <cstring>

#include "services/reward/checkpoint_envelope.h"
#include "tests/fuzz/fuzz_support.h"

using namespace ar3l;
using namespace ar3l::reward;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return -1;
  std::string bytes;
  if (data[0] % 2 == 0) {
    bytes.assign(reinterpret_cast<const char*>(data + 1), size - 1);
  } else {
    if (size < 10) return -1;
    const std::string payload(reinterpret_cast<const char*>(data + 10), size - 10);
    bytes = WrapCheckpoint(payload);
    FUZZ_CHECK(bytes.size() == kCheckpointHeaderBytes + payload.size());
    const auto round_trip = UnwrapCheckpoint(bytes);
    FUZZ_CHECK(round_trip.ok() && *round_trip == payload);
    std::memcpy(&bytes[8 * (data[1] % 3)], data + 2, 8);
  }
  const StatusOr<std::string> payload = UnwrapCheckpoint(bytes);
  if (!payload.ok()) {
    FUZZ_CHECK(payload.status().code() == StatusCode::kInvalidArgument);
    FUZZ_CHECK(payload.status().message().rfind("checkpoint: ", 0) == 0);
    return 0;
  }
  // Accepted: exactly the envelope of its payload.
  FUZZ_CHECK(WrapCheckpoint(*payload) == bytes);
  return 0;
}

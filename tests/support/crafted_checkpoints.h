// Taking a checkpoint apart and putting hostile ones together, for tests of the checkpoint
// checks (services/reward/checkpoint_archive.h). Torch-free. A checkpoint is "AR3LCKP1", the
// payload size and the payload's FNV-1a 64 (both little-endian u64), then the payload:
// LibTorch's zip archive.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace ar3l::testing {

// The payload of a checkpoint (empty when `checkpoint` has no AR3L header), and the reverse:
// a checkpoint around any payload, with a header and checksum that pass.
std::string CheckpointPayload(const std::string& checkpoint);
std::string WrapCheckpoint(const std::string& payload);

struct ZipRecord {
  std::string name;
  std::string data;  // the bytes as stored: the raw deflate stream when `deflated`
  bool deflated = false;
  uint64_t size = 0;  // uncompressed, as the central directory declares it
  uint32_t crc = 0;   // of the uncompressed bytes
};

// Every record of a zip that WriteZip or LibTorch wrote, in central directory order, inflated
// (so stored); empty when it cannot be read.
std::vector<ZipRecord> ReadZip(const std::string& zip);
std::string WriteZip(const std::vector<ZipRecord>& records);

ZipRecord StoredRecord(std::string name, std::string data);
// `size` zero bytes (rounded up to MiB) as a deflated record whose stream is about
// size / 1000 bytes: 1 GiB in 1 MiB.
ZipRecord DeflatedZeros(std::string name, uint64_t size);

ZipRecord* FindRecord(std::vector<ZipRecord>& records, const std::string& name);

// data.pkl with the first storage reference ('storage', type, key, location, numel) changed:
// its key when `key` is not empty, its numel when `numel` >= 0. Empty when the pickle does not
// have the layout LibTorch 1.13 writes.
std::string EditFirstStorage(const std::string& data_pkl, const std::string& key, int64_t numel);

}  // namespace ar3l::testing

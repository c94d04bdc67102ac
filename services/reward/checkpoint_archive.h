// Checks a checkpoint payload (LibTorch's archive: a zip with data.pkl, per-tensor records
// data/<key> and TorchScript class declarations under code/) before LibTorch parses it, so that
// hostile bytes cannot make the loader allocate more than the receiving models need or run
// code. LibTorch trusts the archive: it allocates every record at its declared uncompressed
// size (a 1 MiB deflated record declaring 2 GiB took a loading process from 0.17 to 2.2 GiB peak
// RSS, and then loaded), and it runs any `__setstate__` the code/ records define (one
// allocating 2 GiB ran before the load failed). Torch-free. The work is linear in the payload; the
// memory besides it is bounded by the limits below: tens of MiB at worst (the pickle scan takes up
// to 36 bytes per byte of pickle, measured, as LibTorch's own unpickler does), under 1 MiB for real
// checkpoints.
//
// The layout accepted is what LibTorch 1.13's OutputArchive writes. A LibTorch upgrade that
// adds records or changes the code/ text makes its own checkpoints fail here (the round trips
// in tests/reward/checkpoint_test.cc show it) until this file follows.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "common/status.h"

namespace ar3l::reward {

// Upper bounds of the archive's metadata (every record but tensor data), above what real
// checkpoints hold: data.pkl is 80-100 bytes per tensor (7 KB for the default models, 20 KB per
// ResNet-18 member, so at most ~100 KB within the 512 MiB checkpoint limit), a code/ file at
// most 600 bytes, the central directory 15 KB (default) to 37 KB (one ResNet-18 member).
inline constexpr uint64_t kMaxArchiveRecords = 16384;
inline constexpr uint64_t kMaxCentralDirectoryBytes = 4 << 20;
inline constexpr uint64_t kMaxMetadataRecordBytes = 256 << 10;
inline constexpr uint64_t kMaxMetadataBytes = 8 << 20;

// What a checkpoint must load into: the byte size (numel * element size) of every tensor,
// parameters and buffers, of freshly built models of the expected config, in any order.
struct ArchiveBudget {
  std::vector<uint64_t> tensor_bytes;
};

// Every error is INVALID_ARGUMENT with one line that starts "checkpoint: " and names the record.
class CheckpointArchive {
 public:
  // Everything but the tensor sizes, reading only the central directory and the metadata
  // records (bounded above). Refused:
  //  - a malformed, encrypted or multi-disk zip, 64-bit sizes, a name given twice (names compare
  //    case-insensitively, as LibTorch's lookups do), a record outside the archive's folder or
  //    one that OutputArchive does not write (e.g. the legacy model.json);
  //  - a compressed tensor record (OutputArchive stores them, so a stored one cannot declare
  //    more bytes than the payload has), a metadata record or all of them over the limits;
  //  - a data.pkl that is not a pickle of the kind OutputArchive writes (protocol 2 plain data;
  //    globals only the module classes, _rebuild_tensor_v2, OrderedDict, FloatStorage and
  //    LongStorage), or a storage it references that is not on the CPU or whose record does
  //    not hold exactly numel * element size bytes; a constants.pkl referencing a storage;
  //  - a code/ file with any line but a class header or a plain attribute declaration (so no
  //    method, hence no `__setstate__`, runs while loading).
  static StatusOr<CheckpointArchive> Inspect(std::string_view payload);

  // The text of data.pkl's top-level "config" attribute; empty when it has none.
  const std::string& config_text() const { return config_text_; }

  // The tensor records are exactly as many and as large as the budget's tensors; the first
  // record larger than the largest of them is named with both sizes.
  Status CheckTensors(const ArchiveBudget& budget) const;

 private:
  std::string config_text_;
  std::vector<std::pair<std::string, uint64_t>> tensor_records_;  // name, size, in zip order
};

}  // namespace ar3l::reward

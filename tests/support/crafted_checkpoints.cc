#include "tests/support/crafted_checkpoints.h"

#include <zlib.h>

#include <cstring>

namespace ar3l::testing {
namespace {

constexpr char kMagic[] = "AR3LCKP1";
constexpr size_t kHeaderBytes = 8 + 16;

uint64_t Fnv1a64(const std::string& s) {
  uint64_t hash = 1469598103934665603ULL;
  for (unsigned char c : s) hash = (hash ^ c) * 1099511628211ULL;
  return hash;
}

uint64_t Le(const std::string& s, size_t at, int width) {
  uint64_t v = 0;
  for (int i = width - 1; i >= 0; --i) v = (v << 8) | static_cast<unsigned char>(s[at + i]);
  return v;
}

void PutLe(std::string& out, uint64_t v, int width) {
  for (int i = 0; i < width; ++i) out += static_cast<char>((v >> (8 * i)) & 0xff);
}

std::string Deflate(const std::string& data, int flush, z_stream& stream) {
  std::string out;
  stream.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(data.data()));
  stream.avail_in = static_cast<uInt>(data.size());
  char buffer[1 << 16];
  do {
    stream.next_out = reinterpret_cast<Bytef*>(buffer);
    stream.avail_out = sizeof(buffer);
    deflate(&stream, flush);
    out.append(buffer, sizeof(buffer) - stream.avail_out);
  } while (stream.avail_out == 0);
  return out;
}

std::string Inflate(const std::string& raw, uint64_t size) {
  std::string out(size, '\0');
  z_stream stream{};
  inflateInit2(&stream, -MAX_WBITS);
  stream.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(raw.data()));
  stream.avail_in = static_cast<uInt>(raw.size());
  stream.next_out = reinterpret_cast<Bytef*>(out.data());
  stream.avail_out = static_cast<uInt>(out.size());
  const int result = inflate(&stream, Z_FINISH);
  inflateEnd(&stream);
  return result == Z_STREAM_END ? out : std::string();
}

}  // namespace

std::string CheckpointPayload(const std::string& checkpoint) {
  if (checkpoint.size() < kHeaderBytes || checkpoint.compare(0, 8, kMagic) != 0) return {};
  return checkpoint.substr(kHeaderBytes);
}

std::string WrapCheckpoint(const std::string& payload) {
  std::string bytes = kMagic;
  PutLe(bytes, payload.size(), 8);
  PutLe(bytes, Fnv1a64(payload), 8);
  return bytes + payload;
}

std::vector<ZipRecord> ReadZip(const std::string& zip) {
  const size_t end = zip.rfind(std::string("PK\x05\x06", 4));
  if (end == std::string::npos || end + 22 > zip.size()) return {};
  const uint64_t entries = Le(zip, end + 10, 2), directory = Le(zip, end + 16, 4);
  std::vector<ZipRecord> records;
  size_t at = directory;
  for (uint64_t i = 0; i < entries; ++i) {
    if (at + 46 > zip.size() || Le(zip, at, 4) != 0x02014b50) return {};
    ZipRecord r;
    const uint64_t method = Le(zip, at + 10, 2), compressed = Le(zip, at + 20, 4);
    r.crc = static_cast<uint32_t>(Le(zip, at + 16, 4));
    r.size = Le(zip, at + 24, 4);
    const uint64_t name_bytes = Le(zip, at + 28, 2), local = Le(zip, at + 42, 4);
    r.name = zip.substr(at + 46, name_bytes);
    at += 46 + name_bytes + Le(zip, at + 30, 2) + Le(zip, at + 32, 2);
    const uint64_t data = local + 30 + Le(zip, local + 26, 2) + Le(zip, local + 28, 2);
    r.data = zip.substr(data, compressed);
    if (method == 8) r.data = Inflate(r.data, r.size);
    records.push_back(std::move(r));
  }
  return records;
}

std::string WriteZip(const std::vector<ZipRecord>& records) {
  std::string zip, directory;
  for (const ZipRecord& r : records) {
    const uint64_t local = zip.size();
    auto header = [&](std::string& out, bool central) {
      PutLe(out, central ? 0x02014b50 : 0x04034b50, 4);
      if (central) PutLe(out, 20, 2);  // version made by
      PutLe(out, 20, 2);               // version needed
      PutLe(out, 0, 2);                // flags
      PutLe(out, r.deflated ? 8 : 0, 2);
      PutLe(out, 0, 4);  // time, date
      PutLe(out, r.crc, 4);
      PutLe(out, r.data.size(), 4);
      PutLe(out, r.size, 4);
      PutLe(out, r.name.size(), 2);
      PutLe(out, 0, 2);  // extra
      if (central) {
        PutLe(out, 0, 2);  // comment
        PutLe(out, 0, 2);  // disk
        PutLe(out, 0, 2);  // internal attributes
        PutLe(out, 0, 4);  // external attributes
        PutLe(out, local, 4);
      }
      out += r.name;
    };
    header(zip, false);
    zip += r.data;
    header(directory, true);
  }
  const uint64_t directory_offset = zip.size();
  zip += directory;
  PutLe(zip, 0x06054b50, 4);
  PutLe(zip, 0, 4);  // disks
  PutLe(zip, records.size(), 2);
  PutLe(zip, records.size(), 2);
  PutLe(zip, directory.size(), 4);
  PutLe(zip, directory_offset, 4);
  PutLe(zip, 0, 2);  // comment
  return zip;
}

ZipRecord StoredRecord(std::string name, std::string data) {
  ZipRecord r;
  r.name = std::move(name);
  r.size = data.size();
  r.crc = static_cast<uint32_t>(
      crc32(0, reinterpret_cast<const Bytef*>(data.data()), static_cast<uInt>(data.size())));
  r.data = std::move(data);
  return r;
}

ZipRecord DeflatedZeros(std::string name, uint64_t size) {
  constexpr uint64_t kChunk = 1 << 20;
  const std::string zeros(kChunk, '\0');
  const uint32_t chunk_crc =
      static_cast<uint32_t>(crc32(0, reinterpret_cast<const Bytef*>(zeros.data()), kChunk));
  z_stream stream{};
  deflateInit2(&stream, 9, Z_DEFLATED, -MAX_WBITS, 8, Z_DEFAULT_STRATEGY);
  ZipRecord r;
  r.name = std::move(name);
  r.deflated = true;
  // The first chunk, then one compressed against a window of zeros: that block decodes to the
  // same chunk wherever it follows, so it repeats. Both end byte-aligned (Z_SYNC_FLUSH).
  r.data = Deflate(zeros, Z_SYNC_FLUSH, stream);
  r.size = kChunk;
  r.crc = chunk_crc;
  const std::string next = Deflate(zeros, Z_SYNC_FLUSH, stream);
  for (; r.size < size; r.size += kChunk) {
    r.data += next;
    r.crc = static_cast<uint32_t>(crc32_combine(r.crc, chunk_crc, kChunk));
  }
  r.data += Deflate("", Z_FINISH, stream);  // the final, empty block
  deflateEnd(&stream);
  return r;
}

ZipRecord* FindRecord(std::vector<ZipRecord>& records, const std::string& name) {
  for (ZipRecord& r : records) {
    if (r.name == name) return &r;
  }
  return nullptr;
}

std::string EditFirstStorage(const std::string& pkl, const std::string& key, int64_t numel) {
  const std::string storage("X\x07\x00\x00\x00storage", 12);
  size_t at = pkl.find(storage);
  if (at == std::string::npos) return {};
  at += storage.size();
  auto skip_put = [&] {
    if (pkl[at] == 'q')
      at += 2;
    else if (pkl[at] == 'r')
      at += 5;
  };
  auto skip_get = [&] {
    if (pkl[at] == 'h')
      at += 2;
    else if (pkl[at] == 'j')
      at += 5;
    else
      return false;
    return true;
  };
  skip_put();
  if (pkl[at] == 'c') {  // GLOBAL torch\nFloatStorage\n
    at = pkl.find('\n', pkl.find('\n', at) + 1) + 1;
    skip_put();
  } else if (!skip_get()) {
    return {};
  }
  const size_t key_at = at;
  if (pkl[at] == 'X') {
    at += 5 + Le(pkl, at + 1, 4);
  } else if (!skip_get()) {
    return {};
  }
  const size_t key_end = at;
  skip_put();
  if (pkl.compare(at, 8,
                  std::string("X\x03\x00\x00\x00"
                              "cpu",
                              8)) != 0)
    return {};
  at += 8;
  skip_put();
  const size_t numel_at = at;
  switch (pkl[at]) {
    case 'K': at += 2; break;
    case 'M': at += 3; break;
    case 'J': at += 5; break;
    default: return {};
  }
  if (pkl[at] != 't') return {};
  std::string numel_op = pkl.substr(numel_at, at - numel_at);
  if (numel >= 0) {
    numel_op = "\x8a\x08";  // LONG1, 8 bytes
    PutLe(numel_op, static_cast<uint64_t>(numel), 8);
  }
  std::string key_op = pkl.substr(key_at, key_end - key_at);
  if (!key.empty()) {
    key_op = "X";
    PutLe(key_op, key.size(), 4);
    key_op += key;
  }
  return pkl.substr(0, key_at) + key_op + pkl.substr(key_end, numel_at - key_end) + numel_op +
         pkl.substr(at);
}

}  // namespace ar3l::testing

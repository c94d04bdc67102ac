#include "services/reward/checkpoint_archive.h"

#include <zlib.h>

#include <algorithm>
#include <cctype>
#include <map>
#include <memory>
#include <string>
#include <unordered_map>
#include <unordered_set>
#include <utility>

namespace ar3l::reward {
namespace {

// The zip layout as LibTorch's reader (miniz 2.1.0) interprets it: where it finds the end of
// the central directory, how it reads the zip64 record, which fields it trusts.
constexpr uint32_t kLocalHeaderSignature = 0x04034b50;
constexpr uint32_t kCentralHeaderSignature = 0x02014b50;
constexpr uint32_t kEndSignature = 0x06054b50;
constexpr uint32_t kZip64EndSignature = 0x06064b50;
constexpr uint32_t kZip64LocatorSignature = 0x07064b50;
constexpr uint64_t kLocalHeaderBytes = 30;
constexpr uint64_t kCentralHeaderBytes = 46;
constexpr uint64_t kEndBytes = 22;
constexpr uint64_t kZip64EndBytes = 56;
constexpr uint64_t kZip64LocatorBytes = 20;
constexpr uint64_t kEndSearchBytes = 0xFFFF + kEndBytes + 4096;  // miniz looks no further back
constexpr uint32_t kSizeMax32 = 0xFFFFFFFF;
constexpr uint16_t kEncryptedFlags = 0x1 | 0x20 | 0x40;

Status Bad(const std::string& what) { return InvalidArgumentError("checkpoint: " + what); }

// A name from the archive in a one-line message: printable ASCII, at most 80 characters.
std::string Quoted(std::string_view name) {
  std::string out = "'";
  for (size_t i = 0; i < name.size() && i < 80; ++i) {
    const char c = name[i];
    out += (c >= 0x20 && c < 0x7f && c != '\'') ? c : '?';
  }
  if (name.size() > 80) out += "...";
  return out + "'";
}

std::string Lower(std::string_view s) {  // ASCII only, like miniz's name comparison
  std::string out(s);
  for (char& c : out) {
    if (c >= 'A' && c <= 'Z') c = static_cast<char>(c - 'A' + 'a');
  }
  return out;
}

bool StartsWith(std::string_view s, std::string_view prefix) {
  return s.substr(0, prefix.size()) == prefix;
}

bool EndsWith(std::string_view s, std::string_view suffix) {
  return s.size() >= suffix.size() && s.substr(s.size() - suffix.size()) == suffix;
}

// Little-endian reads; callers check `at + width <= bytes.size()` first.
uint64_t ReadLe(std::string_view bytes, uint64_t at, int width) {
  uint64_t value = 0;
  for (int i = width - 1; i >= 0; --i) {
    value = (value << 8) | static_cast<unsigned char>(bytes[at + i]);
  }
  return value;
}
uint16_t Le16(std::string_view b, uint64_t at) { return static_cast<uint16_t>(ReadLe(b, at, 2)); }
uint32_t Le32(std::string_view b, uint64_t at) { return static_cast<uint32_t>(ReadLe(b, at, 4)); }
uint64_t Le64(std::string_view b, uint64_t at) { return ReadLe(b, at, 8); }

struct Record {
  std::string name;  // as stored; without the archive folder once Inspect has placed it
  uint16_t method = 0;
  uint64_t compressed_size = 0;
  uint64_t size = 0;  // uncompressed: what LibTorch allocates to read it
  uint64_t data_offset = 0;
};

struct CentralDirectory {
  uint64_t entries = 0, size = 0, offset = 0;
};

StatusOr<CentralDirectory> FindCentralDirectory(std::string_view zip) {
  if (zip.size() < kEndBytes) {
    return Bad("not a zip archive (" + std::to_string(zip.size()) + " bytes)");
  }
  // The highest end record with room for its fixed part, as miniz picks it.
  uint64_t end = zip.size() - kEndBytes;
  while (Le32(zip, end) != kEndSignature) {
    if (end == 0 || zip.size() - end >= kEndSearchBytes) {
      return Bad("not a zip archive (no end of central directory)");
    }
    --end;
  }
  CentralDirectory dir;
  uint64_t entries_here = Le16(zip, end + 8), disk = Le16(zip, end + 4);
  uint64_t directory_disk = Le16(zip, end + 6);
  dir.entries = Le16(zip, end + 10);
  dir.size = Le32(zip, end + 12);
  dir.offset = Le32(zip, end + 16);
  if (end >= kZip64LocatorBytes + kZip64EndBytes &&
      Le32(zip, end - kZip64LocatorBytes) == kZip64LocatorSignature) {
    const uint64_t locator = end - kZip64LocatorBytes;
    const uint64_t end64 = Le64(zip, locator + 8);
    if (end64 > zip.size() - kZip64EndBytes) return Bad("zip64 end record out of bounds");
    if (Le32(zip, end64) == kZip64EndSignature) {  // else miniz ignores the locator too
      if (Le64(zip, end64 + 4) < kZip64EndBytes - 12 || Le32(zip, locator + 16) != 1) {
        return Bad("malformed zip64 end record");
      }
      entries_here = Le64(zip, end64 + 24);
      dir.entries = Le64(zip, end64 + 32);
      dir.size = Le64(zip, end64 + 40);
      disk = Le32(zip, end64 + 16);
      directory_disk = Le32(zip, end64 + 20);
      dir.offset = Le64(zip, end64 + 48);
    }
  }
  if (dir.entries != entries_here ||
      ((disk | directory_disk) != 0 && (disk != 1 || directory_disk != 1))) {
    return Bad("multi-disk zip archive");
  }
  if (dir.entries == 0) return Bad("empty zip archive");
  if (dir.entries > kMaxArchiveRecords) {
    return Bad("archive has " + std::to_string(dir.entries) + " records; at most " +
               std::to_string(kMaxArchiveRecords));
  }
  if (dir.size > kMaxCentralDirectoryBytes) {
    return Bad("central directory is " + std::to_string(dir.size) + " bytes; at most " +
               std::to_string(kMaxCentralDirectoryBytes));
  }
  if (dir.size < dir.entries * kCentralHeaderBytes || dir.offset > zip.size() ||
      dir.size > zip.size() - dir.offset) {
    return Bad("central directory out of bounds");
  }
  return dir;
}

// Every central directory entry, in order, with the checks miniz makes (so the records seen here
// are the ones LibTorch will read) and stricter ones: no 64-bit sizes, no encryption, only
// stored and deflated data, lying within the archive.
StatusOr<std::vector<Record>> ReadCentralDirectory(std::string_view zip) {
  auto dir = FindCentralDirectory(zip);
  if (!dir.ok()) return dir.status();
  std::vector<Record> records;
  uint64_t at = dir->offset;
  const uint64_t end = dir->offset + dir->size;
  for (uint64_t i = 0; i < dir->entries; ++i) {
    if (end - at < kCentralHeaderBytes || Le32(zip, at) != kCentralHeaderSignature) {
      return Bad("malformed central directory entry " + std::to_string(i));
    }
    const uint16_t flags = Le16(zip, at + 8);
    Record r;
    r.method = Le16(zip, at + 10);
    r.compressed_size = Le32(zip, at + 20);
    r.size = Le32(zip, at + 24);
    const uint64_t name_bytes = Le16(zip, at + 28);
    const uint64_t entry_bytes =
        kCentralHeaderBytes + name_bytes + Le16(zip, at + 30) + Le16(zip, at + 32);
    const uint16_t disk = Le16(zip, at + 34);
    const uint64_t local = Le32(zip, at + 42);
    if (entry_bytes > end - at)
      return Bad("malformed central directory entry " + std::to_string(i));
    const std::string_view full_name = zip.substr(at + kCentralHeaderBytes, name_bytes);
    r.name = std::string(full_name);
    at += entry_bytes;

    const std::string what = "record " + Quoted(full_name);
    if (r.compressed_size == kSizeMax32 || r.size == kSizeMax32 || local == kSizeMax32) {
      return Bad(what + " has zip64 sizes");
    }
    if (flags & kEncryptedFlags) return Bad(what + " is encrypted");
    if (r.method != 0 && r.method != 8) {
      return Bad(what + " uses compression method " + std::to_string(r.method));
    }
    if ((r.method == 0 && r.compressed_size != r.size) || (r.size != 0 && r.compressed_size == 0)) {
      return Bad(what + " has inconsistent sizes");
    }
    if (disk == 0xFFFF || disk > 1) return Bad(what + " is on another disk");
    if (local > zip.size() || zip.size() - local < kLocalHeaderBytes ||
        Le32(zip, local) != kLocalHeaderSignature) {
      return Bad(what + " has no local header");
    }
    r.data_offset = local + kLocalHeaderBytes + Le16(zip, local + 26) + Le16(zip, local + 28);
    if (r.data_offset > zip.size() || zip.size() - r.data_offset < r.compressed_size) {
      return Bad(what + " runs past the end of the archive");
    }
    records.push_back(std::move(r));
  }
  return records;
}

// A metadata record's bytes (at most its declared size, already bounded): copied when stored,
// inflated when deflated.
StatusOr<std::string> Contents(std::string_view zip, const Record& r) {
  const std::string_view raw = zip.substr(r.data_offset, r.compressed_size);
  if (r.method == 0) return std::string(raw);
  std::string out(r.size, '\0');
  z_stream stream{};
  if (inflateInit2(&stream, -MAX_WBITS) != Z_OK) return Bad("cannot inflate " + Quoted(r.name));
  stream.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(raw.data()));
  stream.avail_in = static_cast<uInt>(raw.size());
  stream.next_out = reinterpret_cast<Bytef*>(out.data());
  stream.avail_out = static_cast<uInt>(out.size());
  const int result = inflate(&stream, Z_FINISH);
  const uint64_t produced = stream.total_out;
  inflateEnd(&stream);
  if (result != Z_STREAM_END || produced != r.size) {
    return Bad("record " + Quoted(r.name) + " does not inflate to its declared " +
               std::to_string(r.size) + " bytes");
  }
  return out;
}

// ---- pickles ----------------------------------------------------------------------------------

struct StorageReference {
  std::string type;  // "FloatStorage" or "LongStorage"
  std::string key;   // the record is data/<key>
  std::string location;
  int64_t numel = 0;
};

bool AllowedGlobal(const std::string& module, const std::string& name) {
  constexpr std::string_view kMangled = "__torch__.___torch_mangle_";
  if (module == "__torch__" ||
      (StartsWith(module, kMangled) && module.size() > kMangled.size() &&
       module.find_first_not_of("0123456789", kMangled.size()) == std::string::npos)) {
    return name == "Module";  // the class of every module OutputArchive writes
  }
  return (module == "torch._utils" && name == "_rebuild_tensor_v2") ||
         (module == "collections" && name == "OrderedDict") ||
         (module == "torch" && (name == "FloatStorage" || name == "LongStorage"));
}

// Runs a pickle's opcodes on a stack of values: every persistent id (storage reference) it
// loads, and the "config" attribute of the object it returns. Linear in the pickle's size, in
// time and memory: a value is 16 bytes, the strings, tuples, dicts and objects it refers to sit
// in arenas, and of a dict only its "config" entry is kept. Opcodes outside protocol 2's plain
// data, globals outside AllowedGlobal and malformed stacks (which LibTorch's own unpickler does
// not all check) are refused.
class PickleScanner {
 public:
  PickleScanner(std::string_view bytes, std::string name) : bytes_(bytes), name_(std::move(name)) {
    tuples_.emplace_back();  // tuple 0: the empty one, shared
  }

  Status Run() {
    while (!stopped_) {
      if (at_ >= bytes_.size()) return Error("ends without STOP");
      AR3L_RETURN_IF_ERROR(Step(static_cast<unsigned char>(bytes_[at_++])));
    }
    return Status::Ok();
  }
  const std::vector<StorageReference>& storages() const { return storages_; }
  // The string value of the returned object's "config" attribute (the last one set, as
  // LibTorch's dict keeps it); empty when there is none.
  std::string ResultConfig() const {
    if (result_.kind != Kind::kObject) return {};
    const int64_t state = object_states_[result_.ref];
    const int64_t config = state < 0 ? -1 : dict_configs_[state];
    return config < 0 ? std::string() : strings_[config];
  }

 private:
  enum class Kind : uint8_t {
    kNone,
    kBool,
    kInt,
    kFloat,
    kString,
    kGlobal,
    kTuple,
    kDict,
    kObject,
    kOpaque
  };
  struct Value {
    Kind kind = Kind::kOpaque;
    uint32_t ref = 0;     // kString, kGlobal: strings_; kTuple: tuples_; kDict: dict_configs_;
                          // kObject: object_states_
    int64_t integer = 0;  // kInt, kBool
  };

  Status Error(const std::string& what) const { return Bad(name_ + " " + what); }
  Status CutOff() const { return Error("is cut off at byte " + std::to_string(at_)); }

  bool Take(uint64_t n, std::string_view* out) {
    if (n > bytes_.size() - at_) return false;
    *out = bytes_.substr(at_, n);
    at_ += n;
    return true;
  }
  bool TakeLe(int width, uint64_t* out) {
    std::string_view raw;
    if (!Take(width, &raw)) return false;
    *out = ReadLe(raw, 0, width);
    return true;
  }
  bool TakeLine(std::string* out) {
    const size_t newline = bytes_.find('\n', at_);
    if (newline == std::string_view::npos) return false;
    *out = std::string(bytes_.substr(at_, newline - at_));
    at_ = newline + 1;
    return true;
  }

  template <typename Arena>
  static uint32_t Add(Arena& arena, typename Arena::value_type item) {
    arena.push_back(std::move(item));
    return static_cast<uint32_t>(arena.size() - 1);
  }
  void Push(Kind kind, uint32_t ref = 0, int64_t integer = 0) {
    stack_.push_back({kind, ref, integer});
  }
  size_t Floor() const { return marks_.empty() ? 0 : marks_.back(); }
  // Pops the top n values; false when the stack above the last mark has fewer.
  bool Pop(size_t n, std::vector<Value>* out = nullptr) {
    if (stack_.size() < Floor() + n) return false;
    if (out != nullptr) out->assign(stack_.end() - n, stack_.end());
    stack_.resize(stack_.size() - n);
    return true;
  }
  // Pops everything above the last mark, and the mark.
  bool PopMark(std::vector<Value>* out) {
    if (marks_.empty() || marks_.back() > stack_.size()) return false;
    const size_t mark = marks_.back();
    marks_.pop_back();
    out->assign(stack_.begin() + mark, stack_.end());
    stack_.resize(mark);
    return true;
  }
  Value* Top() { return stack_.size() > Floor() ? &stack_.back() : nullptr; }
  const std::string& Text(const Value& v) const { return strings_[v.ref]; }

  Status PushString(int length_width) {
    uint64_t length = 0;
    std::string_view text;
    if (!TakeLe(length_width, &length) || !Take(length, &text)) return CutOff();
    Push(Kind::kString, Add(strings_, std::string(text)));
    return Status::Ok();
  }
  Status PushTuple(std::vector<Value> items) {
    Push(Kind::kTuple, items.empty() ? 0 : Add(tuples_, std::move(items)));
    return Status::Ok();
  }
  // Key, value pairs into the dict on top: only a "config" entry is kept. Other targets are
  // LibTorch's to refuse.
  Status AddEntries(const std::vector<Value>& pairs) {
    const Value* target = Top();
    if (target == nullptr || pairs.size() % 2 != 0) return Error("is malformed (SETITEMS)");
    if (target->kind != Kind::kDict) return Status::Ok();
    for (size_t i = 0; i < pairs.size(); i += 2) {
      if (pairs[i].kind == Kind::kString && Text(pairs[i]) == "config") {
        dict_configs_[target->ref] =
            pairs[i + 1].kind == Kind::kString ? static_cast<int64_t>(pairs[i + 1].ref) : -1;
      }
    }
    return Status::Ok();
  }

  Status Memo(uint64_t index) {
    if (Top() == nullptr) return Error("memoizes an empty stack");
    memo_[index] = stack_.back();
    return Status::Ok();
  }
  Status Get(uint64_t index) {
    auto found = memo_.find(index);
    if (found == memo_.end()) return Error("reads memo entry " + std::to_string(index) + " unset");
    stack_.push_back(found->second);
    return Status::Ok();
  }

  Status Global(const std::string& module, const std::string& name) {
    if (!AllowedGlobal(module, name)) {
      return Error("refers to " + Quoted(module + " " + name) + ", which checkpoints do not use");
    }
    Push(Kind::kGlobal, Add(strings_, module + " " + name));
    return Status::Ok();
  }

  Status PersistentId() {
    std::vector<Value> popped;
    if (!Pop(1, &popped)) return Error("is malformed (BINPERSID)");
    const std::vector<Value>* id =
        popped[0].kind == Kind::kTuple ? &tuples_[popped[0].ref] : nullptr;
    if (id == nullptr || id->size() != 5 || (*id)[0].kind != Kind::kString ||
        Text((*id)[0]) != "storage" || (*id)[1].kind != Kind::kGlobal ||
        !StartsWith(Text((*id)[1]), "torch ") || (*id)[2].kind != Kind::kString ||
        (*id)[3].kind != Kind::kString || (*id)[4].kind != Kind::kInt) {
      return Error("has a persistent id that is not ('storage', type, key, location, numel)");
    }
    StorageReference s;
    s.type = Text((*id)[1]).substr(std::string_view("torch ").size());
    s.key = Text((*id)[2]);
    s.location = Text((*id)[3]);
    s.numel = (*id)[4].integer;
    storages_.push_back(std::move(s));
    Push(Kind::kOpaque);
    return Status::Ok();
  }

  Status Step(unsigned char op) {
    uint64_t n = 0;
    std::string_view raw;
    std::vector<Value> items;
    switch (op) {
      case 0x80:  // PROTO
        return Take(1, &raw) ? Status::Ok() : CutOff();
      case '(':  // MARK
        marks_.push_back(stack_.size());
        return Status::Ok();
      case '.':  // STOP
        stopped_ = true;
        if (!stack_.empty()) result_ = stack_.back();
        return Status::Ok();
      case 'N': Push(Kind::kNone); return Status::Ok();
      case 0x88: Push(Kind::kBool, 0, 1); return Status::Ok();  // NEWTRUE
      case 0x89: Push(Kind::kBool, 0, 0); return Status::Ok();  // NEWFALSE
      case 'K':                                                 // BININT1
      case 'M':                                                 // BININT2
        if (!TakeLe(op == 'K' ? 1 : 2, &n)) return CutOff();
        Push(Kind::kInt, 0, static_cast<int64_t>(n));
        return Status::Ok();
      case 'J':  // BININT
        if (!TakeLe(4, &n)) return CutOff();
        Push(Kind::kInt, 0, static_cast<int32_t>(static_cast<uint32_t>(n)));
        return Status::Ok();
      case 0x8a: {  // LONG1: little-endian two's complement in n <= 8 bytes
        if (!TakeLe(1, &n) || n > 8 || !Take(n, &raw)) return Error("has a malformed LONG1");
        uint64_t value = n == 0 ? 0 : ReadLe(raw, 0, static_cast<int>(n));
        if (n > 0 && n < 8 && ((value >> (8 * n - 1)) & 1)) value |= ~uint64_t{0} << (8 * n);
        Push(Kind::kInt, 0, static_cast<int64_t>(value));
        return Status::Ok();
      }
      case 'G':  // BINFLOAT
        if (!Take(8, &raw)) return CutOff();
        Push(Kind::kFloat);
        return Status::Ok();
      case 'X': return PushString(4);   // BINUNICODE
      case 0x8c: return PushString(1);  // SHORT_BINUNICODE
      case 0x8d: return PushString(8);  // BINUNICODE8
      case ')': return PushTuple({});   // EMPTY_TUPLE
      case 0x85:                        // TUPLE1
      case 0x86:                        // TUPLE2
      case 0x87:                        // TUPLE3
        if (!Pop(op - 0x84, &items)) return Error("is malformed (TUPLE1-3)");
        return PushTuple(std::move(items));
      case 't':  // TUPLE
        if (!PopMark(&items)) return Error("is malformed (TUPLE)");
        return PushTuple(std::move(items));
      case ']':  // EMPTY_LIST
        Push(Kind::kOpaque);
        return Status::Ok();
      case 'l':  // LIST
        if (!PopMark(&items)) return Error("is malformed (LIST)");
        Push(Kind::kOpaque);
        return Status::Ok();
      case '}':  // EMPTY_DICT
        Push(Kind::kDict, Add(dict_configs_, -1));
        return Status::Ok();
      case 'd':  // DICT
        if (!PopMark(&items)) return Error("is malformed (DICT)");
        Push(Kind::kDict, Add(dict_configs_, -1));
        return AddEntries(items);
      case 'a':  // APPEND
        if (!Pop(1) || Top() == nullptr) return Error("is malformed (APPEND)");
        return Status::Ok();
      case 'e':  // APPENDS
        if (!PopMark(&items) || Top() == nullptr) return Error("is malformed (APPENDS)");
        return Status::Ok();
      case 's':  // SETITEM
        if (!Pop(2, &items)) return Error("is malformed (SETITEM)");
        return AddEntries(items);
      case 'u':  // SETITEMS
        if (!PopMark(&items)) return Error("is malformed (SETITEMS)");
        return AddEntries(items);
      case 'q':  // BINPUT
      case 'r':  // LONG_BINPUT
        if (!TakeLe(op == 'q' ? 1 : 4, &n)) return CutOff();
        return Memo(n);
      case 'h':  // BINGET
      case 'j':  // LONG_BINGET
        if (!TakeLe(op == 'h' ? 1 : 4, &n)) return CutOff();
        return Get(n);
      case 'c': {  // GLOBAL
        std::string module, name;
        if (!TakeLine(&module) || !TakeLine(&name)) return CutOff();
        return Global(module, name);
      }
      case 'R':  // REDUCE: callable, args -> result
        if (!Pop(2)) return Error("is malformed (REDUCE)");
        Push(Kind::kOpaque);
        return Status::Ok();
      case 0x81:  // NEWOBJ: class, args -> object
        if (!Pop(2, &items)) return Error("is malformed (NEWOBJ)");
        if (items[0].kind == Kind::kGlobal) {
          Push(Kind::kObject, Add(object_states_, -1));
        } else {
          Push(Kind::kOpaque);
        }
        return Status::Ok();
      case 'b': {  // BUILD: object, state -> object
        if (!Pop(1, &items) || Top() == nullptr) return Error("is malformed (BUILD)");
        if (Top()->kind == Kind::kObject && items[0].kind == Kind::kDict) {
          object_states_[Top()->ref] = items[0].ref;
        }
        return Status::Ok();
      }
      case 'Q':  // BINPERSID
        return PersistentId();
      default: {
        static const char kHex[] = "0123456789abcdef";
        return Error(std::string("uses pickle opcode 0x") + kHex[op >> 4] + kHex[op & 15] +
                     " at byte " + std::to_string(at_ - 1) + ", which checkpoints do not use");
      }
    }
  }

  std::string_view bytes_;
  std::string name_;
  size_t at_ = 0;
  bool stopped_ = false;
  std::vector<Value> stack_;
  std::vector<size_t> marks_;
  std::unordered_map<uint64_t, Value> memo_;
  std::vector<std::string> strings_;
  std::vector<std::vector<Value>> tuples_;
  std::vector<int64_t> dict_configs_;   // per dict: strings_ index of its "config" value, or -1
  std::vector<int64_t> object_states_;  // per object: dict_configs_ index of its state, or -1
  std::vector<StorageReference> storages_;
  Value result_;
};

// ---- code/ ------------------------------------------------------------------------------------

bool IsIdentifier(std::string_view s) {
  if (s.empty() || !(std::isalpha(static_cast<unsigned char>(s[0])) || s[0] == '_')) return false;
  for (char c : s) {
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '_')) return false;
  }
  return true;
}

bool IsAttributeName(std::string_view s) {  // registered names: "weight", "0", "metrics.updates"
  if (s.empty()) return false;
  for (char c : s) {
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '.')) return false;
  }
  return true;
}

// A type such as Tensor, int or __torch__.___torch_mangle_3.Module: names, dots, brackets and
// commas only, nested at most 4 deep. Never a call.
bool IsTypeExpression(std::string_view s) {
  if (s.empty() || s.size() > 256) return false;
  int depth = 0;
  for (char c : s) {
    if (c == '[') {
      if (++depth > 4) return false;
    } else if (c == ']') {
      if (--depth < 0) return false;
    } else if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '.' || c == ',' ||
                 c == ' ')) {
      return false;
    }
  }
  return depth == 0;
}

// ["weight", "bias", ] as OutputArchive lists a module's parameters and buffers.
bool IsNameList(std::string_view s) {
  if (!StartsWith(s, "[") || !EndsWith(s, "]")) return false;
  s = s.substr(1, s.size() - 2);
  while (!s.empty()) {
    if (!StartsWith(s, "\"")) return false;
    const size_t close = s.find('"', 1);
    if (close == std::string_view::npos || !IsAttributeName(s.substr(1, close - 1))) return false;
    s = s.substr(close + 1);
    if (!StartsWith(s, ", ")) return false;
    s = s.substr(2);
  }
  return true;
}

bool IsDeclarationLine(std::string_view line) {
  if (line.empty()) return true;
  if (StartsWith(line, "class ")) {
    return line.size() > 15 && EndsWith(line, "(Module):") &&
           IsIdentifier(line.substr(6, line.size() - 6 - std::string_view("(Module):").size()));
  }
  if (!StartsWith(line, "  ")) return false;
  const std::string_view body = line.substr(2);
  for (std::string_view list : {"__parameters__ = ", "__buffers__ = "}) {
    if (StartsWith(body, list)) return IsNameList(body.substr(list.size()));
  }
  if (body == "__annotations__ = []") return true;
  constexpr std::string_view kAnnotation = "__annotations__[\"";
  if (StartsWith(body, kAnnotation)) {
    const size_t close = body.find("\"] = ", kAnnotation.size());
    return close != std::string_view::npos &&
           IsAttributeName(body.substr(kAnnotation.size(), close - kAnnotation.size())) &&
           IsTypeExpression(body.substr(close + 5));
  }
  const size_t colon = body.find(" : ");
  return colon != std::string_view::npos && IsIdentifier(body.substr(0, colon)) &&
         IsTypeExpression(body.substr(colon + 3));
}

Status CheckDeclarations(std::string_view text, const std::string& name) {
  size_t line_number = 1;
  for (size_t begin = 0; begin <= text.size(); ++line_number) {
    size_t end = text.find('\n', begin);
    if (end == std::string_view::npos) end = text.size();
    if (!IsDeclarationLine(text.substr(begin, end - begin))) {
      return Bad(Quoted(name) + " line " + std::to_string(line_number) +
                 " is not a class header or an attribute declaration (checkpoints carry no "
                 "TorchScript code)");
    }
    begin = end + 1;
  }
  return Status::Ok();
}

// ---- the archive --------------------------------------------------------------------------------

enum class RecordKind { kTensor, kDataPickle, kConstantsPickle, kVersion, kCode, kDebugInfo };

bool Classify(const std::string& lower, RecordKind* kind) {
  if (StartsWith(lower, "data/")) {
    *kind = RecordKind::kTensor;
    return lower.size() > 5 && lower.find('/', 5) == std::string::npos;
  }
  if (lower == "data.pkl")
    *kind = RecordKind::kDataPickle;
  else if (lower == "constants.pkl")
    *kind = RecordKind::kConstantsPickle;
  else if (lower == "version" || lower == ".data/version")
    *kind = RecordKind::kVersion;
  else if (StartsWith(lower, "code/") && EndsWith(lower, ".py"))
    *kind = RecordKind::kCode;
  else if (StartsWith(lower, "code/") && EndsWith(lower, ".py.debug_pkl"))
    *kind = RecordKind::kDebugInfo;
  else
    return false;
  return true;
}

uint64_t ElementBytes(const std::string& storage_type) {
  if (storage_type == "FloatStorage") return 4;
  if (storage_type == "LongStorage") return 8;
  return 0;
}

}  // namespace

StatusOr<CheckpointArchive> CheckpointArchive::Inspect(std::string_view payload) {
  auto records = ReadCentralDirectory(payload);
  if (!records.ok()) return records.status();

  // LibTorch prefixes every lookup with the first record's folder and compares names
  // case-insensitively.
  const size_t slash = (*records)[0].name.find('/');
  if (slash == std::string::npos) {
    return Bad("record " + Quoted((*records)[0].name) + " is not in a folder");
  }
  const std::string folder = Lower((*records)[0].name.substr(0, slash + 1));

  CheckpointArchive archive;
  std::unordered_map<std::string, const Record*> tensors;  // lower-case name -> record
  std::vector<std::pair<RecordKind, const Record*>> metadata;
  std::unordered_set<std::string> seen;
  uint64_t metadata_bytes = 0;
  for (Record& r : *records) {
    const std::string lower = Lower(r.name);
    if (!StartsWith(lower, folder)) {
      return Bad("record " + Quoted(r.name) + " is outside the archive folder");
    }
    r.name = r.name.substr(folder.size());
    const std::string relative = lower.substr(folder.size());
    if (!seen.insert(relative).second) return Bad("record " + Quoted(r.name) + " appears twice");
    RecordKind kind;
    if (!Classify(relative, &kind)) return Bad("unexpected record " + Quoted(r.name));
    if (kind == RecordKind::kTensor) {
      if (r.method != 0) {
        return Bad("record " + Quoted(r.name) + " declares " + std::to_string(r.size) +
                   " bytes compressed to " + std::to_string(r.compressed_size) +
                   "; tensor records are stored uncompressed");
      }
      tensors.emplace(relative, &r);
      archive.tensor_records_.emplace_back(r.name, r.size);
      continue;
    }
    if (r.size > kMaxMetadataRecordBytes) {
      return Bad("record " + Quoted(r.name) + " declares " + std::to_string(r.size) +
                 " bytes; metadata records are at most " + std::to_string(kMaxMetadataRecordBytes));
    }
    metadata_bytes += r.size;
    if (metadata_bytes > kMaxMetadataBytes) {
      return Bad("metadata records exceed " + std::to_string(kMaxMetadataBytes) + " bytes");
    }
    metadata.emplace_back(kind, &r);
  }

  bool has_data = false;
  for (const auto& [kind, r] : metadata) {
    if (kind == RecordKind::kVersion || kind == RecordKind::kDebugInfo) continue;
    auto contents = Contents(payload, *r);
    if (!contents.ok()) return contents.status();
    if (kind == RecordKind::kCode) {
      AR3L_RETURN_IF_ERROR(CheckDeclarations(*contents, r->name));
      continue;
    }
    PickleScanner pickle(*contents, r->name);
    AR3L_RETURN_IF_ERROR(pickle.Run());
    if (kind == RecordKind::kConstantsPickle) {
      if (!pickle.storages().empty()) {
        return Bad(r->name + " holds tensors; checkpoints have no constants");
      }
      continue;
    }
    has_data = true;
    archive.config_text_ = pickle.ResultConfig();
    for (const StorageReference& s : pickle.storages()) {
      const std::string what = "data.pkl storage " + Quoted(s.key);
      const uint64_t element_bytes = ElementBytes(s.type);
      if (element_bytes == 0) {
        return Bad(what + " is a " + Quoted(s.type) + ", not float32 or int64");
      }
      if (s.location != "cpu") return Bad(what + " is on " + Quoted(s.location) + ", not the CPU");
      if (s.numel < 0) return Bad(what + " has " + std::to_string(s.numel) + " elements");
      if (s.numel == 0) continue;  // LibTorch reads nothing for an empty storage
      auto record = tensors.find(Lower("data/" + s.key));
      if (record == tensors.end()) return Bad(what + " has no record " + Quoted("data/" + s.key));
      const uint64_t size = record->second->size;
      if (static_cast<uint64_t>(s.numel) > size / element_bytes ||
          static_cast<uint64_t>(s.numel) * element_bytes != size) {
        return Bad(what + " declares " + std::to_string(s.numel) + " elements of " +
                   std::to_string(element_bytes) + " bytes; its record holds " +
                   std::to_string(size) + " bytes");
      }
    }
  }
  if (!has_data) return Bad("no data.pkl in the archive");
  return archive;
}

Status CheckpointArchive::CheckTensors(const ArchiveBudget& budget) const {
  uint64_t largest = 0;
  std::map<uint64_t, uint64_t> unmatched;  // size -> how many of the budget's tensors
  for (uint64_t bytes : budget.tensor_bytes) {
    largest = std::max(largest, bytes);
    ++unmatched[bytes];
  }
  for (const auto& [name, size] : tensor_records_) {
    if (size > largest) {
      return Bad("record " + Quoted(name) + " declares " + std::to_string(size) +
                 " bytes; the model needs at most " + std::to_string(largest) + " per tensor");
    }
  }
  for (const auto& [name, size] : tensor_records_) {
    auto match = unmatched.find(size);
    if (match == unmatched.end()) {
      return Bad("record " + Quoted(name) + " holds " + std::to_string(size) +
                 " bytes, the size of no further tensor of the model");
    }
    if (--match->second == 0) unmatched.erase(match);
  }
  if (!unmatched.empty()) {
    return Bad("the archive has " + std::to_string(tensor_records_.size()) +
               " tensor records; the model has " + std::to_string(budget.tensor_bytes.size()) +
               " tensors");
  }
  return Status::Ok();
}

}  // namespace ar3l::reward

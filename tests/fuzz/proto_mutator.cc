#include "tests/fuzz/proto_mutator.h"

#include <google/protobuf/descriptor.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <utility>
#include <vector>

extern "C" size_t LLVMFuzzerMutate(uint8_t* data, size_t size, size_t max_size);

namespace ar3l::fuzz {
namespace {

using google::protobuf::Descriptor;
using google::protobuf::FieldDescriptor;
using google::protobuf::Message;
using google::protobuf::Reflection;

constexpr int kMaxDepth = 6;
constexpr int kMaxRepeated = 64;

struct Slot {
  Message* message;
  const FieldDescriptor* field;
};

void CollectSlots(Message* message, int depth, std::vector<Slot>* slots) {
  const Descriptor* descriptor = message->GetDescriptor();
  const Reflection* reflection = message->GetReflection();
  for (int i = 0; i < descriptor->field_count(); ++i) {
    const FieldDescriptor* field = descriptor->field(i);
    slots->push_back({message, field});
    if (field->cpp_type() != FieldDescriptor::CPPTYPE_MESSAGE || depth >= kMaxDepth) continue;
    if (field->is_repeated()) {
      for (int j = 0; j < reflection->FieldSize(*message, field); ++j) {
        CollectSlots(reflection->MutableRepeatedMessage(message, field, j), depth + 1, slots);
      }
    } else if (reflection->HasField(*message, field)) {
      CollectSlots(reflection->MutableMessage(message, field), depth + 1, slots);
    }
  }
}

template <typename T>
T Pick(std::mt19937_64& rng, std::initializer_list<T> values) {
  return values.begin()[rng() % values.size()];
}

template <typename T>
T IntegerValue(std::mt19937_64& rng, T old) {
  using L = std::numeric_limits<T>;
  switch (rng() % 4) {
    case 0: return static_cast<T>(rng());
    case 1:
      return static_cast<T>(static_cast<uint64_t>(old) + rng() % 3 - 1);  // no signed overflow
    case 2: return static_cast<T>(rng() % 100);
    default:
      return Pick<T>(rng, {T(0),
                           T(1),
                           T(2),
                           T(16),
                           T(64),
                           T(84),
                           T(255),
                           T(1000),
                           T(1001),
                           T(4096),
                           T(10000),
                           T(100000),
                           static_cast<T>(1u << 20),
                           static_cast<T>((1u << 20) + 1),
                           static_cast<T>(1u << 30),
                           static_cast<T>(1u << 31),
                           static_cast<T>(uint64_t{1} << 32),
                           static_cast<T>(uint64_t{1} << 53),
                           static_cast<T>(uint64_t{1} << 63),
                           static_cast<T>((uint64_t{1} << 63) - 1),
                           L::max(),
                           L::min(),
                           static_cast<T>(-1)});
  }
}

template <typename T>
T RealValue(std::mt19937_64& rng, T old) {
  using L = std::numeric_limits<T>;
  switch (rng() % 4) {
    case 0:
      return static_cast<T>(std::ldexp(double(rng() % 2000001) / 1e6 - 1.0, int(rng() % 64) - 32));
    case 1: return old * Pick<T>(rng, {T(-1), T(0.5), T(2), T(10)});
    default:
      return Pick<T>(
          rng, {T(0), -T(0), T(1), T(-1), T(0.5), T(0.52), T(0.99), T(1e-4), T(1) - L::epsilon(),
                T(1) + L::epsilon(), L::infinity(), -L::infinity(), L::quiet_NaN(), L::denorm_min(),
                L::max(), L::lowest(), static_cast<T>(1e300)});
  }
}

// A tiny valid PNG (2x2 RGB), so that image fields reach the decoder now and then.
const std::string& TinyPng() {
  static const std::string png(
      "\x89\x50\x4e\x47\x0d\x0a\x1a\x0a\x00\x00\x00\x0d\x49\x48\x44\x52\x00\x00"
      "\x00\x02\x00\x00\x00\x02\x08\x02\x00\x00\x00\xfd\xd4\x9a\x73\x00\x00\x00"
      "\x11\x49\x44\x41\x54\x78\xda\x63\xf8\xcf\xc0\xc0\xf0\x1f\x8c\x80\x18\x00"
      "\x1d\xf0\x03\xfd\xae\x3f\xe2\x38\x00\x00\x00\x00\x49\x45\x4e\x44\xae\x42"
      "\x60\x82",
      74);
  return png;
}

std::string StringValue(std::mt19937_64& rng, const Message& owner, const FieldDescriptor* field,
                        std::string old, size_t max_bytes) {
  const bool image_data =
      field->name() == "data" && owner.GetDescriptor()->full_name() == "ar3l.v1.Image";
  switch (rng() % (image_data ? 7 : 5)) {
    case 0: return "";
    case 1: {
      if (old.size() * 2 + 16 > max_bytes) return old;
      return old + old;
    }
    case 2:
      return Pick<std::string>(rng, {"s",
                                     "session-1",
                                     "env-0",
                                     "ep-1",
                                     "gemini",
                                     "openai",
                                     "anthropic",
                                     "scripted",
                                     "S1",
                                     "S2",
                                     "S2+CoT",
                                     "S1_2",
                                     "S2_2",
                                     "cnn",
                                     "resnet18",
                                     "vgg",
                                     "move the block to the goal",
                                     std::string(300, 'x'),
                                     std::string(5000, 'g'),
                                     std::string("a\nb"),
                                     std::string("\0", 1)});
    case 5: return TinyPng();
    case 6: {  // a raw frame of the size its siblings say, when that is small
      const Reflection* r = owner.GetReflection();
      const Descriptor* d = owner.GetDescriptor();
      const uint64_t w = r->GetUInt32(owner, d->FindFieldByName("width"));
      const uint64_t h = r->GetUInt32(owner, d->FindFieldByName("height"));
      if (w * h * 3 > max_bytes) return old;
      return std::string(w * h * 3, static_cast<char>(rng()));
    }
    default: {  // libFuzzer's own byte mutations (and its dictionary)
      const size_t capacity = std::min(max_bytes, std::max<size_t>(64, old.size() * 2));
      if (old.size() > capacity) return old;
      const size_t used = old.size();
      old.resize(capacity);
      old.resize(LLVMFuzzerMutate(reinterpret_cast<uint8_t*>(old.data()), used, capacity));
      // A string field must be UTF-8 or the message does not parse: mostly keep it ASCII.
      if (field->type() == FieldDescriptor::TYPE_STRING && rng() % 8 != 0) {
        for (char& c : old) c &= 0x7f;
      }
      return old;
    }
  }
}

// Sets a singular scalar (or one element of a repeated one, index >= 0) to a new value.
void SetScalar(Message* m, const FieldDescriptor* f, int index, std::mt19937_64& rng,
               size_t max_bytes) {
  const Reflection* r = m->GetReflection();
  const bool rep = index >= 0;
#define AR3L_SET(Type, Value)                                                       \
  do {                                                                              \
    if (rep) {                                                                      \
      r->SetRepeated##Type(m, f, index, Value(r->GetRepeated##Type(*m, f, index))); \
    } else {                                                                        \
      r->Set##Type(m, f, Value(r->Get##Type(*m, f)));                               \
    }                                                                               \
  } while (0)
  switch (f->cpp_type()) {
    case FieldDescriptor::CPPTYPE_INT32:
      AR3L_SET(Int32, [&](int32_t v) { return IntegerValue<int32_t>(rng, v); });
      break;
    case FieldDescriptor::CPPTYPE_INT64:
      AR3L_SET(Int64, [&](int64_t v) { return IntegerValue<int64_t>(rng, v); });
      break;
    case FieldDescriptor::CPPTYPE_UINT32:
      AR3L_SET(UInt32, [&](uint32_t v) { return IntegerValue<uint32_t>(rng, v); });
      break;
    case FieldDescriptor::CPPTYPE_UINT64:
      AR3L_SET(UInt64, [&](uint64_t v) { return IntegerValue<uint64_t>(rng, v); });
      break;
    case FieldDescriptor::CPPTYPE_DOUBLE:
      AR3L_SET(Double, [&](double v) { return RealValue<double>(rng, v); });
      break;
    case FieldDescriptor::CPPTYPE_FLOAT:
      AR3L_SET(Float, [&](float v) { return RealValue<float>(rng, v); });
      break;
    case FieldDescriptor::CPPTYPE_BOOL: AR3L_SET(Bool, [](bool v) { return !v; }); break;
    case FieldDescriptor::CPPTYPE_ENUM: {
      const auto* e = f->enum_type();
      const int value = rng() % 4 == 0
                            ? Pick<int>(rng, {-1, 4, 7, 99, 1 << 30})
                            : e->value(static_cast<int>(rng() % e->value_count()))->number();
      if (rep) {
        r->SetRepeatedEnumValue(m, f, index, value);
      } else {
        r->SetEnumValue(m, f, value);
      }
      break;
    }
    case FieldDescriptor::CPPTYPE_STRING:
      AR3L_SET(String,
               [&](std::string v) { return StringValue(rng, *m, f, std::move(v), max_bytes); });
      break;
    case FieldDescriptor::CPPTYPE_MESSAGE: break;
  }
#undef AR3L_SET
}

void AddScalar(Message* m, const FieldDescriptor* f, std::mt19937_64& rng, size_t max_bytes) {
  const Reflection* r = m->GetReflection();
  switch (f->cpp_type()) {
    case FieldDescriptor::CPPTYPE_INT32: r->AddInt32(m, f, 0); break;
    case FieldDescriptor::CPPTYPE_INT64: r->AddInt64(m, f, 0); break;
    case FieldDescriptor::CPPTYPE_UINT32: r->AddUInt32(m, f, 0); break;
    case FieldDescriptor::CPPTYPE_UINT64: r->AddUInt64(m, f, 0); break;
    case FieldDescriptor::CPPTYPE_DOUBLE: r->AddDouble(m, f, 0); break;
    case FieldDescriptor::CPPTYPE_FLOAT: r->AddFloat(m, f, 0); break;
    case FieldDescriptor::CPPTYPE_BOOL: r->AddBool(m, f, false); break;
    case FieldDescriptor::CPPTYPE_ENUM: r->AddEnumValue(m, f, 0); break;
    case FieldDescriptor::CPPTYPE_STRING: r->AddString(m, f, ""); break;
    case FieldDescriptor::CPPTYPE_MESSAGE: return;
  }
  SetScalar(m, f, r->FieldSize(*m, f) - 1, rng, max_bytes);
}

}  // namespace

void MutateMessage(Message* message, std::mt19937_64& rng, size_t max_bytes) {
  std::vector<Slot> slots;
  CollectSlots(message, 0, &slots);
  if (slots.empty()) return;
  const Slot slot = slots[rng() % slots.size()];
  Message* m = slot.message;
  const FieldDescriptor* f = slot.field;
  const Reflection* r = m->GetReflection();
  const bool is_message = f->cpp_type() == FieldDescriptor::CPPTYPE_MESSAGE;

  if (f->is_repeated()) {
    const int size = r->FieldSize(*m, f);
    const int choice = static_cast<int>(rng() % 5);
    if ((choice == 0 || size == 0) && size < kMaxRepeated) {  // grow: new or a copy
      if (is_message) {
        Message* added = r->AddMessage(m, f);
        if (size > 0 && rng() % 2 == 0) added->CopyFrom(r->GetRepeatedMessage(*m, f, rng() % size));
        MutateMessage(added, rng, max_bytes);
      } else {
        AddScalar(m, f, rng, max_bytes);
      }
    } else if (choice == 1 && size > 0) {
      r->RemoveLast(m, f);
    } else if (choice == 2 && size > 1) {
      r->SwapElements(m, f, static_cast<int>(rng() % size), static_cast<int>(rng() % size));
    } else if (choice == 3 && size > 0 && size < kMaxRepeated && is_message) {
      r->AddMessage(m, f)->CopyFrom(r->GetRepeatedMessage(*m, f, rng() % size));
    } else if (size > 0) {
      const int index = static_cast<int>(rng() % size);
      if (is_message) {
        MutateMessage(r->MutableRepeatedMessage(m, f, index), rng, max_bytes);
      } else {
        SetScalar(m, f, index, rng, max_bytes);
      }
    }
    return;
  }
  if (is_message) {
    if (r->HasField(*m, f) && rng() % 3 == 0) {
      r->ClearField(m, f);
    } else {
      MutateMessage(r->MutableMessage(m, f), rng, max_bytes);
    }
    return;
  }
  // Optional scalars (proto3 `optional`, oneof members): cleared now and then.
  if (f->has_presence() && r->HasField(*m, f) && rng() % 4 == 0) {
    r->ClearField(m, f);
    return;
  }
  SetScalar(m, f, -1, rng, max_bytes);
}

}  // namespace ar3l::fuzz

// A small structure-aware mutator for protobuf messages (libprotobuf-mutator is not packaged
// in Debian): one change at a time through reflection, picked among every field of the
// message tree: scalars set to boundary values (0, -1, 2^31, 2^63, max, inf, nan, ...),
// strings and bytes mutated by libFuzzer or replaced, optional fields set or cleared,
// sub-messages created or cleared, repeated fields grown, shrunk or shuffled. The wire
// format stays valid, so the fuzzer spends its time on what the handlers do with the values.
#pragma once

#include <google/protobuf/message.h>

#include <cstddef>
#include <random>

namespace ar3l::fuzz {

// Applies one mutation to `message`. Strings and bytes stay below max_string_bytes.
void MutateMessage(google::protobuf::Message* message, std::mt19937_64& rng,
                   size_t max_string_bytes);

}  // namespace ar3l::fuzz

// Every request message the handlers decode (proto/ar3l/v1/*.proto), decoded from bytes as
// gRPC does (ParseFromArray on the method's request type), then run through what the
// handlers do before the engine, storage or a VLM is involved:
//   CreateSession       SettingsFromProto (+ Validate); a config that passes must come back
//                       the same through SettingsToProto and through the stored text
//                       (ToText -> FromText: what a restart reads)
//   ComputeRewards, StreamRewards, RelabelRewards
//                       ViewObservations, then the engine's DecodeRequest (env ids, frame
//                       decoding at the model size)
//   IngestLabels        SubmissionFromProto per label
//   ImportCheckpoint    the checkpoint envelope (UnwrapCheckpoint)
//   LabelPair           ViewOfProtoImage and DecodeRgb of both images
//   the others          decoding and re-encoding (their checks are one-liners on fields)
// The engine itself (LibTorch) is not linked: see tests/fuzz/README.md.
//
// Input: calls, each a method byte (value % kMethods, in the order of kMethods below), the
// length of its request as a varint, then the request bytes. A structure-aware mutator
// (proto_mutator.h) changes one field of one request at a time, with raw byte mutations of
// the wire format now and then.
#include <google/protobuf/message.h>
#include <google/protobuf/stubs/logging.h>

#include <cmath>
#include <cstring>
#include <memory>
#include <opencv2/core/utility.hpp>
#include <random>
#include <string>
#include <vector>

#include "ar3l/v1/labeler_service.pb.h"
#include "ar3l/v1/reward_service.pb.h"
#include "common/image.h"
#include "services/reward/checkpoint_envelope.h"
#include "services/reward/engine/frame_intake.h"
#include "services/reward/server/convert.h"
#include "services/server_support/proto_image.h"
#include "tests/fuzz/fuzz_support.h"
#include "tests/fuzz/proto_methods.h"
#include "tests/fuzz/proto_mutator.h"

using namespace ar3l;
using namespace ar3l::reward;
using google::protobuf::Message;

namespace {

const Message& Prototype(uint8_t method) {
  static const Message* const kPrototypes[kMethods] = {
      &v1::CreateSessionRequest::default_instance(),
      &v1::GetSessionRequest::default_instance(),
      &v1::ListSessionsRequest::default_instance(),
      &v1::DeleteSessionRequest::default_instance(),
      &v1::ComputeRewardsRequest::default_instance(),
      &v1::ComputeRewardsRequest::default_instance(),  // StreamRewards' messages
      &v1::LeaseQueriesRequest::default_instance(),
      &v1::IngestLabelsRequest::default_instance(),
      &v1::FailQueriesRequest::default_instance(),
      &v1::GetModelInfoRequest::default_instance(),
      &v1::TrainRequest::default_instance(),
      &v1::ExportCheckpointRequest::default_instance(),
      &v1::Checkpoint::default_instance(),  // ImportCheckpoint's request
      &v1::RelabelRewardsRequest::default_instance(),
      &v1::GetStatsRequest::default_instance(),
      &v1::LabelPairRequest::default_instance(),
      &v1::GetLabelerStatsRequest::default_instance(),
  };
  return *kPrototypes[method % kMethods];
}

struct Call {
  uint8_t method = 0;
  std::string bytes;
};

constexpr size_t kMaxCalls = 8;

std::vector<Call> Decode(const uint8_t* data, size_t size) {
  std::vector<Call> calls;
  size_t pos = 0;
  while (pos < size && calls.size() < kMaxCalls) {
    Call call;
    call.method = data[pos++] % kMethods;
    uint64_t length = 0;
    for (int shift = 0; pos < size && shift < 35; shift += 7) {
      const uint8_t byte = data[pos++];
      length |= uint64_t(byte & 0x7f) << shift;
      if ((byte & 0x80) == 0) break;
    }
    length = std::min<uint64_t>(length, size - pos);
    call.bytes.assign(reinterpret_cast<const char*>(data + pos), length);
    pos += length;
    calls.push_back(std::move(call));
  }
  return calls;
}

std::string Encode(const std::vector<Call>& calls) {
  std::string out;
  for (const Call& call : calls) {
    out += static_cast<char>(call.method);
    uint64_t length = call.bytes.size();
    do {
      out += static_cast<char>((length & 0x7f) | (length > 0x7f ? 0x80 : 0));
      length >>= 7;
    } while (length != 0);
    out += call.bytes;
  }
  return out;
}

// The engine's decode limits, smaller (fast runs; same code), and a small model input.
constexpr DecodeLimits kLimits{/*max_side=*/2048, /*max_pixels=*/512 * 512};

ModelConfig SmallModel() {
  ModelConfig model;
  model.input_width = 16;
  model.input_height = 12;
  return model;
}

void Observations(const google::protobuf::RepeatedPtrField<v1::Observation>& observations) {
  const server::ObservationViews views = server::ViewObservations(observations);
  FUZZ_CHECK(views.invalid.size() == static_cast<size_t>(observations.size()));
  FUZZ_CHECK(views.usable.size() == views.position.size());
  size_t invalid = 0;
  for (const auto& status : views.invalid) invalid += status.has_value();
  FUZZ_CHECK(invalid + views.usable.size() == views.invalid.size());
  for (size_t i = 0; i < views.usable.size(); ++i) {
    const size_t at = views.position[i];
    FUZZ_CHECK(at < views.invalid.size() && !views.invalid[at]);
    FUZZ_CHECK(i == 0 || at > views.position[i - 1]);
    const ObservationView& view = views.usable[i];
    FUZZ_CHECK(!view.ground_truth || std::isfinite(*view.ground_truth));
    FUZZ_CHECK(!view.env_reward || std::isfinite(*view.env_reward));
    FUZZ_CHECK(view.frame.size == observations.Get(static_cast<int>(at)).frame().data().size());
  }
  for (const auto& status : views.invalid) {
    if (status) FUZZ_CHECK(status->code() == StatusCode::kInvalidArgument);
  }
  const ModelConfig model = SmallModel();
  const DecodedRequest batch = DecodeRequest(views.usable, model, kLimits);
  FUZZ_CHECK(batch.results.size() == views.usable.size());
  FUZZ_CHECK(batch.frames.size() == batch.positions.size());
  for (size_t i = 0; i < batch.positions.size(); ++i) {
    FUZZ_CHECK(batch.positions[i] < views.usable.size());
    FUZZ_CHECK(batch.frames[i] != nullptr);
  }
  if (!batch.frames.empty()) {
    const std::vector<float> input =
        EncoderInput(batch.frames.data(), batch.frames.size(), model, /*pool=*/nullptr);
    FUZZ_CHECK(input.size() == batch.frames.size() * 3 * 16 * 12);
    for (float v : input) FUZZ_CHECK(v >= 0.0f && v <= 1.0f);
  }
}

void CreateSession(const v1::CreateSessionRequest& request) {
  const StatusOr<SessionSettings> settings = server::SettingsFromProto(request.config());
  if (!settings.ok()) {
    FUZZ_CHECK(settings.status().code() == StatusCode::kInvalidArgument);
    return;
  }
  FUZZ_CHECK(settings->Validate().ok());
  // What the session stores is what it reads back at the next restart.
  const std::string text = settings->ToText();
  const StatusOr<SessionSettings> restored = SessionSettings::FromText(text);
  FUZZ_CHECK(restored.ok());
  FUZZ_CHECK(restored->ToText() == text);
  // And what GetSession reports creates the same session again.
  const StatusOr<SessionSettings> again =
      server::SettingsFromProto(server::SettingsToProto(*settings));
  FUZZ_CHECK(again.ok());
  FUZZ_CHECK(again->ToText() == text);
}

void IngestLabels(const v1::IngestLabelsRequest& request) {
  for (int i = 0; i < request.labels_size(); ++i) {
    const std::string where = "labels[" + std::to_string(i) + "]";
    const auto submission = server::SubmissionFromProto(request.labels(i), where);
    if (!submission.ok()) {
      FUZZ_CHECK(submission.status().code() == StatusCode::kInvalidArgument);
      FUZZ_CHECK(submission.status().message().rfind(where, 0) == 0);
      continue;
    }
    FUZZ_CHECK(request.labels(i).has_label());
    if (const auto* inline_label = std::get_if<storage::InlineLabel>(&*submission)) {
      FUZZ_CHECK(inline_label->first.data == request.labels(i).inline_pair().first().data());
      FUZZ_CHECK(inline_label->first.width >= 0 && inline_label->second.height >= 0);
    }
  }
}

void LabelPair(const v1::LabelPairRequest& request) {
  for (const v1::Image* image : {&request.first(), &request.second()}) {
    const StatusOr<ImageView> view = ViewOfProtoImage(*image, "first");
    if (!view.ok()) continue;
    (void)DecodeRgb(*view, kLimits);
  }
}

void Handle(uint8_t method, const Message& request) {
  switch (method) {
    case kCreateSession:
      CreateSession(static_cast<const v1::CreateSessionRequest&>(request));
      break;
    case kComputeRewards:
    case kStreamRewards:
      Observations(static_cast<const v1::ComputeRewardsRequest&>(request).observations());
      break;
    case kRelabelRewards:
      Observations(static_cast<const v1::RelabelRewardsRequest&>(request).observations());
      break;
    case kIngestLabels: IngestLabels(static_cast<const v1::IngestLabelsRequest&>(request)); break;
    case kImportCheckpoint: {
      const auto payload = UnwrapCheckpoint(static_cast<const v1::Checkpoint&>(request).data());
      if (payload.ok())
        FUZZ_CHECK(payload->size() + kCheckpointHeaderBytes ==
                   static_cast<const v1::Checkpoint&>(request).data().size());
      break;
    }
    case kLabelPair: LabelPair(static_cast<const v1::LabelPairRequest&>(request)); break;
    default: break;
  }
}

}  // namespace

static void IgnoreProtobufLog(google::protobuf::LogLevel, const char*, int, const std::string&) {}

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  cv::setNumThreads(0);
  // Invalid UTF-8 in a string field is refused (the handler's INVALID_ARGUMENT); the log
  // line that comes with each would slow the run and bury the report.
  google::protobuf::SetLogHandler(IgnoreProtobufLog);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  for (const Call& call : Decode(data, size)) {
    std::unique_ptr<Message> request(Prototype(call.method).New());
    // A message that does not parse ends the call INVALID_ARGUMENT; nothing more to do.
    if (!request->ParseFromArray(call.bytes.data(), static_cast<int>(call.bytes.size()))) continue;
    Handle(call.method, *request);
    // Encoding is deterministic for a given message: decode(encode(m)) encodes the same.
    const std::string encoded = request->SerializeAsString();
    std::unique_ptr<Message> again(request->New());
    FUZZ_CHECK(again->ParseFromString(encoded));
    FUZZ_CHECK(again->SerializeAsString() == encoded);
  }
  return 0;
}

extern "C" size_t LLVMFuzzerMutate(uint8_t* data, size_t size, size_t max_size);

extern "C" size_t LLVMFuzzerCustomMutator(uint8_t* data, size_t size, size_t max_size,
                                          unsigned int seed) {
  std::mt19937_64 rng(seed);
  std::vector<Call> calls = Decode(data, size);
  const unsigned choice = rng() % 16;
  if (choice == 0 || calls.empty()) return LLVMFuzzerMutate(data, size, max_size);
  Call& call = calls[rng() % calls.size()];
  if (choice == 1 && calls.size() < kMaxCalls) {  // another call, often a copy
    Call added = rng() % 2 ? call : Call{static_cast<uint8_t>(rng() % kMethods), ""};
    calls.insert(calls.begin() + rng() % (calls.size() + 1), std::move(added));
  } else if (choice == 2 && calls.size() > 1) {
    calls.erase(calls.begin() + rng() % calls.size());
  } else if (choice == 3) {  // the same bytes as another method's request
    call.method = static_cast<uint8_t>(rng() % kMethods);
  } else if (choice == 4) {  // raw bytes of one request
    const size_t capacity = std::max<size_t>(64, call.bytes.size() * 2);
    const size_t used = call.bytes.size();
    call.bytes.resize(capacity);
    call.bytes.resize(
        LLVMFuzzerMutate(reinterpret_cast<uint8_t*>(call.bytes.data()), used, capacity));
  } else {
    std::unique_ptr<Message> request(Prototype(call.method).New());
    if (!request->ParseFromString(call.bytes)) request->Clear();
    const int mutations = 1 + static_cast<int>(rng() % 3);
    for (int i = 0; i < mutations; ++i) fuzz::MutateMessage(request.get(), rng, max_size / 2);
    call.bytes = request->SerializeAsString();
  }
  const std::string encoded = Encode(calls);
  if (encoded.size() > max_size) return LLVMFuzzerMutate(data, size, max_size);
  std::memcpy(data, encoded.data(), encoded.size());
  return encoded.size();
}

extern "C" size_t LLVMFuzzerCustomCrossOver(const uint8_t* data1, size_t size1,
                                            const uint8_t* data2, size_t size2, uint8_t* out,
                                            size_t max_out_size, unsigned int seed) {
  std::mt19937_64 rng(seed);
  std::vector<Call> first = Decode(data1, size1);
  const std::vector<Call> second = Decode(data2, size2);
  if (!second.empty()) {
    const Call& taken = second[rng() % second.size()];
    if (!first.empty() && rng() % 2) {
      first[rng() % first.size()] = taken;
    } else if (first.size() < kMaxCalls) {
      first.insert(first.begin() + rng() % (first.size() + 1), taken);
    }
  }
  const std::string encoded = Encode(first);
  if (encoded.size() > max_out_size) return 0;
  std::memcpy(out, encoded.data(), encoded.size());
  return encoded.size();
}

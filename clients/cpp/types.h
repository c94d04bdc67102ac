// Plain result and input structs of the AR3L C++ client (what trainers and labelers handle
// instead of the wire messages where that is simpler).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "ar3l/v1/common.pb.h"
#include "clients/cpp/result.h"

namespace ar3l::client {

// The rewards of one observation, or why it got none.
struct RewardItem {
  float absolute = 0;  // mean of the absolute ensemble, in [-1, 1]
  float relative = 0;  // -1, 0 or +1 versus the frame of step t - k
  float dual = 0;      // alpha * absolute_term + (1 - alpha) * relative
  uint64_t model_version = 0;
  // The ensembles' uncertainty and the absolute term of `dual` (see ar3l.v1.Reward).
  float absolute_std = 0;
  float relative_p_forward = 0.5f, relative_p_backward = 0.5f;
  float relative_std_forward = 0, relative_std_backward = 0;
  float absolute_term = 0;
  std::optional<Error> error;  // set: this observation was rejected, the numbers are 0

  bool ok() const { return !error.has_value(); }
};

// The answer to one ComputeRewards request (unary or one message of a stream).
struct RewardBatch {
  uint64_t request_id = 0;
  // One item per observation of the request, in request order; empty when `error` is set.
  std::vector<RewardItem> items;
  // Streams only: the whole request failed (e.g. NOT_FOUND for an unknown session); the stream
  // goes on. A unary ComputeRewards reports such problems as its Result's error instead.
  std::optional<Error> error;

  bool ok() const { return !error.has_value(); }
};

// The answer to one RelabelRewards call: one item per observation sent, in order, all scored
// by the model snapshot `model_version`.
struct RelabelResult {
  uint64_t model_version = 0;
  std::vector<RewardItem> items;
};

// A preference query leased to a labeler: "is `second` closer to `goal` than `first`?".
struct LeasedQuery {
  int64_t id = 0;
  std::string session_id;
  std::string goal;
  v1::Image first;   // PNG or JPEG, width and height set
  v1::Image second;  // encoded like `first`
  // The trainer's ground-truth scores of the two frames, when it sent them (scripted teacher).
  std::optional<double> ground_truth_first;
  std::optional<double> ground_truth_second;
  int64_t lease_deadline_unix_ms = 0;
  uint32_t attempts = 0;  // failed or expired attempts before this lease
};

// Where a label came from (stored with it for audits).
struct LabelProvenance {
  std::string source_backend = "scripted";  // "gemini", "openai", "anthropic", "scripted", ...
  std::string model;                        // VLM model name; empty for the scripted teacher
  std::string prompt_style;                 // "S1", "S2", "S2+CoT", "S1_2", "S2_2"
  std::string raw_answer;
  uint32_t latency_ms = 0;
  uint32_t input_tokens = 0;
  uint32_t output_tokens = 0;
};

// Label values: 1 = the second image is closer to the goal, 0 = the first one is, -1 = equal
// or unsure.
inline constexpr int32_t kSecondBetter = 1;
inline constexpr int32_t kFirstBetter = 0;
inline constexpr int32_t kUnsure = -1;

// A label for a leased query (idempotent by query id: the first label wins).
struct QueryLabel {
  int64_t query_id = 0;
  int32_t label = kUnsure;
  LabelProvenance provenance;
  // Routing only (not sent in the message): the leased query's session. When every label of a
  // call names the same one, the call carries it as ar3l-session-id, so a session-routing proxy
  // sends it to the replica that leased the query (docs/scaling.md).
  std::string session_id;
};

// A label for a frame pair labelled elsewhere (e.g. offline); every one adds a pair.
struct PairLabel {
  std::string session_id;
  v1::Image first;
  v1::Image second;
  std::optional<double> ground_truth_first;
  std::optional<double> ground_truth_second;
  int32_t label = kUnsure;
  LabelProvenance provenance;
};

// What happened to one ingested label.
struct LabelOutcome {
  enum class Kind { kAccepted, kDuplicate, kRejected };
  Kind kind = Kind::kRejected;
  std::string reason;    // why it was rejected; empty otherwise
  int64_t label_id = 0;  // the stored label (new or already there); 0 when rejected

  bool accepted() const { return kind == Kind::kAccepted; }
};

// A leased query given back unlabelled.
struct QueryFailure {
  int64_t query_id = 0;
  std::string reason;  // e.g. "unparseable answer"; never an API key
};

// What happened to one given-back query.
struct FailOutcome {
  // PENDING (will be leased again) or FAILED (attempt cap reached); unspecified on error.
  v1::Query::Status status = v1::Query::STATUS_UNSPECIFIED;
  std::optional<Error> error;  // NOT_FOUND, FAILED_PRECONDITION (already labelled or failed)

  bool ok() const { return !error.has_value(); }
};

}  // namespace ar3l::client

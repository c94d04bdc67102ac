// Plain records that go in and out of the storage repositories. Times are Unix epoch
// milliseconds supplied by the caller (storage has no clock of its own); byte payloads
// (encoded images, checkpoints) are held in std::string, as protobuf `bytes` are.
#pragma once

#include <cstdint>
#include <optional>
#include <string>

namespace ar3l::storage {

struct Session {
  std::string id;               // non-empty, chosen by the caller
  std::string goal;             // the natural-language goal, non-empty
  std::string config;           // opaque to storage (the reward service's serialised config)
  int64_t model_version = 0;    // output only on Create (a new session starts at 0)
  int64_t created_unix_ms = 0;  // output only
};

enum class ImageEncoding { kPng, kJpeg, kRaw };

// "png", "jpeg" or "raw", as stored in the frames table.
const char* ImageEncodingName(ImageEncoding encoding);

// One observation frame as the caller supplies it.
struct Frame {
  std::string env_id;
  std::string episode_id;
  int64_t step = 0;  // >= 0
  ImageEncoding encoding = ImageEncoding::kPng;
  // For kRaw both must be > 0 and data.size() == width * height * 3 (RGB8, row-major HWC).
  // For encoded images they describe the decoded size (0 when unknown).
  int width = 0;
  int height = 0;
  std::string data;                    // non-empty
  std::optional<double> ground_truth;  // only the scripted teacher and accuracy reports use it
};

// A frame as stored.
struct StoredFrame {
  int64_t id = 0;
  std::string session_id;
  Frame frame;
  int64_t size_bytes = 0;
  int64_t created_unix_ms = 0;
};

enum class QueryStatus { kPending, kLeased, kLabelled, kFailed };

// "pending", "leased", "labelled" or "failed".
const char* QueryStatusName(QueryStatus status);

// How the sampler chose a query's pair.
struct QuerySelection {
  // "uniform", "disagreement" or "entropy"; "" for queries stored before schema version 3.
  std::string strategy = "uniform";
  std::optional<double> score;  // the strategy's score of the pair; none for uniform draws
};

// A preference query: "which of these two frames is closer to the goal?".
struct Query {
  int64_t id = 0;
  std::string session_id;
  int64_t first_frame_id = 0;
  int64_t second_frame_id = 0;
  QueryStatus status = QueryStatus::kPending;
  std::optional<int64_t> lease_deadline_unix_ms;  // set exactly while leased
  std::string labeler_id;                         // the labeler holding, or last holding, the lease
  int attempts = 0;                               // failed or expired attempts so far
  std::string last_error;
  int64_t created_unix_ms = 0;
  int64_t updated_unix_ms = 0;
  QuerySelection selection;
};

// What a labeler receives from Lease: the query, its session's goal and both frames.
struct LeasedQuery {
  Query query;
  std::string goal;
  StoredFrame first;
  StoredFrame second;
};

struct LeaseRequest {
  std::optional<std::string> session_id;  // nullopt: any session
  int max_queries = 1;                    // 1..kMaxLeaseBatch
  int64_t lease_ms = 0;                   // 1..kMaxLeaseMs
  std::string labeler_id;                 // recorded for diagnostics, may be empty
};

// Which queries QueryRepository::ListForSession returns (every field optional but limit).
struct QueryListFilter {
  std::optional<QueryStatus> status;
  std::optional<int> label;           // -1, 0 or 1, as LabelRecord::label
  std::optional<std::string> source;  // a label's source_backend, e.g. "human"
  std::optional<int64_t> before_id;   // the previous page's last id
  int limit = 20;
};

struct QueryStatusCounts {
  int64_t pending = 0;
  int64_t leased = 0;
  int64_t labelled = 0;
  int64_t failed = 0;
};

// A VLM's verdict on a pair and where it came from.
struct LabelRecord {
  int label = 0;               // 1: second better, 0: first better, -1: equal/unsure
  std::string source_backend;  // e.g. "gemini", "openai", "scripted"
  std::string model;
  std::string prompt_style;
  std::string raw_answer;
  int64_t latency_ms = 0;
  int64_t input_tokens = 0;
  int64_t output_tokens = 0;
};

struct StoredLabel {
  int64_t id = 0;
  std::optional<int64_t> query_id;  // nullopt for inline pairs
  std::string session_id;
  int64_t first_frame_id = 0;
  int64_t second_frame_id = 0;
  LabelRecord record;
  int64_t created_unix_ms = 0;
  // Set on a human overrule (LabelRepository::InsertOverrule): the label it replaces in
  // training. An overrule has no query_id of its own.
  std::optional<int64_t> overrules_label_id;
};

// The source_backend of labels a person gave (the inspector), which take precedence over a
// VLM's label of the same pair.
inline constexpr char kHumanSource[] = "human";

// A label with both of its frames: one training example.
struct LabelledPair {
  StoredLabel label;
  StoredFrame first;
  StoredFrame second;
};

// What training needs of a label without its frames' bytes: the frames are fetched by id
// when a minibatch needs them (services/reward/training_frames.h).
struct TrainingLabelRef {
  int64_t label_id = 0;
  int64_t first_frame_id = 0;
  int64_t second_frame_id = 0;
  int label = 0;                    // as LabelRecord::label
  std::optional<int64_t> query_id;  // nullopt for inline pairs; an overrule's: its pair's query
  // An overrule: the label (read earlier, its id is lower) whose label this one replaces.
  std::optional<int64_t> overrules_label_id;
  // The frames' ground truth, when the trainer sent one (accuracy reports only).
  std::optional<double> first_ground_truth, second_ground_truth;
};

// A label for a leased query.
struct QueryLabel {
  int64_t query_id = 0;
  LabelRecord record;
};

// A pair labelled elsewhere (offline batch labelling): frames and label arrive together.
struct InlineLabel {
  std::string session_id;
  Frame first;
  Frame second;
  LabelRecord record;
};

// The per-item result of label ingestion. A storage failure (disk, I/O) is not an outcome:
// it fails the whole call, and nothing of it is kept.
struct LabelOutcome {
  enum class Kind { kAccepted, kDuplicate, kRejected };
  Kind kind = Kind::kRejected;
  int64_t label_id = 0;  // the new label (kAccepted) or the one already stored (kDuplicate)
  std::string reason;    // why, for kRejected
  std::string session_id;  // the session the label is for, when known (for statistics)
};

struct Checkpoint {
  std::string session_id;
  int64_t version = 0;
  std::string blob;
  std::string metrics;  // opaque to storage (JSON)
  int64_t created_unix_ms = 0;
};

// A checkpoint without its blob.
struct CheckpointInfo {
  int64_t version = 0;
  int64_t size_bytes = 0;
  std::string metrics;
  int64_t created_unix_ms = 0;
};

struct VlmCacheEntry {
  std::string answer;
  std::string backend;
  std::string model;
  int64_t input_tokens = 0;
  int64_t output_tokens = 0;
  int64_t created_unix_ms = 0;  // output only: set by Put
  int64_t hits = 0;             // output only: Get calls that found the entry, this one included
};

}  // namespace ar3l::storage

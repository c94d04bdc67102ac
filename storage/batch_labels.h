// Results of offline labelling jobs (`ar3l-labeler batch` and `eval`): one row per (job, item),
// written as each item finishes so that a killed job resumes where it stopped, plus which
// labelled items were already pushed to which reward session (inline pairs are not
// deduplicated by the server, so a rerun must not send them twice).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "common/status.h"

namespace ar3l::storage {
namespace internal {
class SharedConnection;
}

enum class BatchItemStatus {
  kLabelled,  // the backend gave a label
  kInvalid,   // the backend answered without a label (unparseable, safety block, skip)
  kFailed,    // no answer (retries exhausted, timeout, bad image, ...): retried by a rerun
};

// "labelled", "invalid" or "failed", as stored.
const char* BatchItemStatusName(BatchItemStatus status);

struct BatchLabelRow {
  std::string job;       // non-empty
  std::string item_key;  // non-empty, unique within the job, e.g. "CartPole-v1/1/23"
  int64_t ordinal = 0;   // the item's position in the job's item list (listing order)
  std::string task;
  std::string first_ref;     // where Image 1 came from: a file path or "frame:<id>"
  std::string second_ref;    // likewise for Image 2
  std::optional<int> truth;  // the dataset's label (-1, 0 or 1) when known
  BatchItemStatus status = BatchItemStatus::kFailed;
  std::optional<int> label;  // -1, 0 or 1; set exactly when status is kLabelled
  std::string error;         // the invalid reason or the error; empty when labelled
  std::string raw_answers;   // opaque to storage (the labeler stores a JSON array of turns)
  std::string backend;
  std::string model;
  std::string prompt_style;
  // Opaque to storage: a fingerprint of the settings that produced the answer (the labeler
  // asks again when they changed).
  std::string settings;
  int64_t latency_ms = 0;
  int64_t input_tokens = 0;
  int64_t output_tokens = 0;
  int64_t attempts = 0;
  bool cached = false;
  int64_t created_unix_ms = 0;  // output only: set by Put
};

// One item accepted by a reward server, with the id the server gave its label.
struct BatchPush {
  std::string item_key;
  int64_t label_id = 0;
};

// What a rerun needs to know about a stored item.
struct BatchItemState {
  BatchItemStatus status = BatchItemStatus::kFailed;
  std::string settings;
};

struct BatchStatusCounts {
  int64_t labelled = 0;
  int64_t invalid = 0;
  int64_t failed = 0;

  int64_t total() const { return labelled + invalid + failed; }
};

// Every method is safe to call from several threads; each write commits before it returns.
class BatchLabelRepository {
 public:
  explicit BatchLabelRepository(internal::SharedConnection& shared) : shared_(shared) {}

  // Inserts the row, or replaces the one with the same (job, item_key) (a retried item).
  // INVALID_ARGUMENT for an empty job or key, a label or truth outside {-1, 0, 1}, a label
  // that does not match the status, negative counts or oversized text.
  Status Put(const BatchLabelRow& row, int64_t now_ms);
  // nullopt when the job has no such item.
  StatusOr<std::optional<BatchLabelRow>> Get(const std::string& job, const std::string& item_key);
  // Every row of the job, by ordinal, then key.
  StatusOr<std::vector<BatchLabelRow>> List(const std::string& job);
  // item_key -> state for every row of the job (what a rerun skips or retries).
  StatusOr<std::unordered_map<std::string, BatchItemState>> States(const std::string& job);
  StatusOr<BatchStatusCounts> Count(const std::string& job);

  // Records that these items of the job were accepted by `destination` (e.g.
  // "127.0.0.1:50051/session-1"), in one transaction; an item pushed again is updated. NOT_FOUND
  // (nothing recorded) when one of the items has no row.
  Status MarkPushed(const std::string& job, const std::vector<BatchPush>& pushes,
                    const std::string& destination, int64_t now_ms);
  // The items of the job already pushed to `destination`.
  StatusOr<std::unordered_set<std::string>> PushedKeys(const std::string& job,
                                                       const std::string& destination);

 private:
  internal::SharedConnection& shared_;
};

}  // namespace ar3l::storage

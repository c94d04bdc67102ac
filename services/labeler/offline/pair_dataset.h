// What `batch` and `eval` label: items (one image pair each, with its goal and, when known,
// the true label) read from a pair folder (the layout of ../shared/datasets/vlm-pairs) or
// sampled from the stored frames of a reward-service session, and the images behind them.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "common/image.h"
#include "common/status.h"

namespace ar3l::storage {
class Database;
}

namespace ar3l::labeler {

// Where an item's image comes from: a file path, or "frame:<id>" for a reward-database frame.
inline constexpr char kFrameRefPrefix[] = "frame:";

struct BatchItem {
  std::string key;   // unique within a job, e.g. "CartPole-v1/1/23" or "s1/12-40"
  std::string task;  // the dataset task, or the session id
  std::string goal;
  std::string first_ref;     // Image 1
  std::string second_ref;    // Image 2
  std::optional<int> truth;  // 1 = Image 2 better, 0 = not (Image 1 better or no difference)
  // Scores for the scripted teacher (VLM backends ignore them): a frame's own ground truth, or
  // for a dataset pair its label as scores (Image 2: label, Image 1: 1 - label).
  std::optional<double> ground_truth_first;
  std::optional<double> ground_truth_second;
};

// The goal prompts of the paper's tasks (its table "Tasks, simulation suites, and goal
// prompts"), by task folder name.
const std::map<std::string, std::string>& DefaultGoals();

// Reads "task<TAB>goal" lines ('#' comments and blank lines skipped). INVALID_ARGUMENT naming
// the line for a malformed one.
StatusOr<std::map<std::string, std::string>> ReadGoalsFile(const std::string& path);

struct PairFolderOptions {
  std::string dir;
  std::vector<std::string> tasks;  // empty: every task folder
  std::string goal;                // non-empty: the goal of every task
  // Goals by task, consulted before DefaultGoals().
  std::map<std::string, std::string> goals;
};

// The pairs of `dir/<task>/<label>/<id>0.<ext>` (Image 1) and `<id>1.<ext>` (Image 2), label 0
// or 1, ext png/jpg/jpeg. Order: tasks by name; within a task by pair id (numerically), label
// 0 before 1 for the same id, so that any prefix (--limit) is balanced between the labels.
// INVALID_ARGUMENT for an unknown task in `tasks` or a task without a goal; NOT_FOUND for a
// missing folder; FAILED_PRECONDITION for a pair missing one of its images.
StatusOr<std::vector<BatchItem>> ReadPairFolder(const PairFolderOptions& options);

struct FramePairOptions {
  std::string session_id;
  int64_t pairs = 100;  // capped at the number of distinct pairs
  uint64_t seed = 1;
  std::string goal;  // non-empty: instead of the session's goal
};

// `pairs` distinct unordered pairs of the session's stored frames, sampled uniformly with a
// generator seeded by `seed` (the same frames and seed give the same pairs, so a rerun resumes
// the same job), each in random order. Truth (1 when the second frame's ground truth is
// higher, else 0) when both frames have one. NOT_FOUND for an unknown session;
// FAILED_PRECONDITION when it has fewer than two frames.
StatusOr<std::vector<BatchItem>> SampleFramePairs(storage::Database& reward_db,
                                                  const FramePairOptions& options);

// An image's bytes as stored, with what the labeler and the reward service need to know.
struct LoadedImage {
  ImageEncoding encoding = ImageEncoding::kPng;
  std::string bytes;
  uint32_t width = 0;  // 0 when unknown (PNG/JPEG files); set for raw frames
  uint32_t height = 0;
  std::optional<double> ground_truth;  // a frame's own, if it has one

  ImageView view() const;
};

// Loads images by reference. Safe to use from several threads.
class ImageLoader {
 public:
  // `reward_db` may be null when no reference names a frame.
  explicit ImageLoader(storage::Database* reward_db) : reward_db_(reward_db) {}

  // A PNG or JPEG file (judged by its first bytes), or a frame. NOT_FOUND for a missing file
  // or frame; INVALID_ARGUMENT for a file that is neither PNG nor JPEG; FAILED_PRECONDITION for
  // a frame reference without a reward database.
  StatusOr<LoadedImage> Load(const std::string& ref) const;

 private:
  StatusOr<LoadedImage> LoadFrame(const std::string& ref) const;

  storage::Database* const reward_db_;
};

}  // namespace ar3l::labeler

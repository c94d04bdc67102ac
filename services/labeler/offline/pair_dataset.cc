#include "services/labeler/offline/pair_dataset.h"

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <fstream>
#include <random>
#include <set>
#include <sstream>
#include <utility>

#include "storage/database.h"

namespace ar3l::labeler {
namespace {

namespace fs = std::filesystem;

struct PairFiles {
  std::string first;
  std::string second;
};

// Pair id -> files, per label folder.
using LabelFolder = std::map<std::string, PairFiles>;

std::string Trim(const std::string& text) {
  const size_t begin = text.find_first_not_of(" \t\r\n");
  if (begin == std::string::npos) return "";
  const size_t end = text.find_last_not_of(" \t\r\n");
  return text.substr(begin, end - begin + 1);
}

bool AllDigits(const std::string& text) {
  return !text.empty() && std::all_of(text.begin(), text.end(),
                                      [](unsigned char c) { return std::isdigit(c) != 0; });
}

// Numeric ids in numeric order ("2" before "10"), then any others by text.
bool PairIdLess(const std::string& a, const std::string& b) {
  const bool a_digits = AllDigits(a), b_digits = AllDigits(b);
  if (a_digits != b_digits) return a_digits;
  if (a_digits && a.size() != b.size()) return a.size() < b.size();
  return a < b;
}

bool IsImageExtension(std::string ext) {
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return ext == ".png" || ext == ".jpg" || ext == ".jpeg";
}

StatusOr<LabelFolder> ReadLabelFolder(const fs::path& folder) {
  LabelFolder pairs;
  std::error_code error;
  for (const fs::directory_entry& entry : fs::directory_iterator(folder, error)) {
    std::error_code type_error;
    if (!entry.is_regular_file(type_error) ||
        !IsImageExtension(entry.path().extension().string())) {
      continue;
    }
    const std::string stem = entry.path().stem().string();
    const char which = stem.empty() ? '\0' : stem.back();
    if (stem.size() < 2 || (which != '0' && which != '1')) {
      return FailedPreconditionError("unexpected image " + entry.path().string() +
                                     " (names are <pair id>0 for Image 1, <pair id>1 for Image 2)");
    }
    PairFiles& files = pairs[stem.substr(0, stem.size() - 1)];
    std::string& slot = which == '0' ? files.first : files.second;
    if (!slot.empty()) {
      return FailedPreconditionError("two files for the same image: " + slot + " and " +
                                     entry.path().string());
    }
    slot = entry.path().string();
  }
  if (error) return NotFoundError("cannot list " + folder.string() + ": " + error.message());
  for (const auto& [id, files] : pairs) {
    if (files.first.empty() || files.second.empty()) {
      return FailedPreconditionError("pair " + id + " in " + folder.string() + " lacks Image " +
                                     (files.first.empty() ? "1" : "2"));
    }
  }
  return pairs;
}

StatusOr<std::string> GoalOf(const std::string& task, const PairFolderOptions& options) {
  if (!options.goal.empty()) return options.goal;
  if (auto it = options.goals.find(task); it != options.goals.end()) return it->second;
  const auto& defaults = DefaultGoals();
  if (auto it = defaults.find(task); it != defaults.end()) return it->second;
  return InvalidArgumentError("no goal for task \"" + task +
                              "\": pass --goal TEXT or --goals-file FILE (task<TAB>goal lines)");
}

// Task folder names that hold at least one label folder.
StatusOr<std::vector<std::string>> ListTasks(const fs::path& root) {
  std::vector<std::string> tasks;
  std::error_code error;
  for (const fs::directory_entry& entry : fs::directory_iterator(root, error)) {
    std::error_code type_error;
    if (!entry.is_directory(type_error)) continue;
    if (fs::is_directory(entry.path() / "0", type_error) ||
        fs::is_directory(entry.path() / "1", type_error)) {
      tasks.push_back(entry.path().filename().string());
    }
  }
  if (error) return NotFoundError("cannot list " + root.string() + ": " + error.message());
  std::sort(tasks.begin(), tasks.end());
  return tasks;
}

// One task's items, ids interleaved across labels (0/0, 1/0, 0/1, 1/1, ...).
StatusOr<std::vector<BatchItem>> ReadTask(const fs::path& root, const std::string& task,
                                          const std::string& goal) {
  std::map<int, LabelFolder> by_label;
  std::set<std::string, decltype(&PairIdLess)> ids(&PairIdLess);
  for (int label : {0, 1}) {
    const fs::path folder = root / task / std::to_string(label);
    std::error_code type_error;
    if (!fs::is_directory(folder, type_error)) continue;
    StatusOr<LabelFolder> pairs = ReadLabelFolder(folder);
    if (!pairs.ok()) return pairs.status();
    for (const auto& [id, files] : *pairs) ids.insert(id);
    by_label[label] = std::move(*pairs);
  }
  std::vector<BatchItem> items;
  for (const std::string& id : ids) {
    for (const auto& [label, pairs] : by_label) {
      auto it = pairs.find(id);
      if (it == pairs.end()) continue;
      BatchItem item;
      item.key = task + "/" + std::to_string(label) + "/" + id;
      item.task = task;
      item.goal = goal;
      item.first_ref = it->second.first;
      item.second_ref = it->second.second;
      item.truth = label;
      item.ground_truth_first = 1.0 - label;
      item.ground_truth_second = static_cast<double>(label);
      items.push_back(std::move(item));
    }
  }
  return items;
}

ImageEncoding FromStorage(storage::ImageEncoding encoding) {
  switch (encoding) {
    case storage::ImageEncoding::kJpeg: return ImageEncoding::kJpeg;
    case storage::ImageEncoding::kRaw: return ImageEncoding::kRawRgb8;
    case storage::ImageEncoding::kPng: return ImageEncoding::kPng;
  }
  return ImageEncoding::kPng;
}

StatusOr<ImageEncoding> SniffEncoding(const std::string& bytes, const std::string& path) {
  if (bytes.rfind("\x89PNG\r\n\x1a\n", 0) == 0) return ImageEncoding::kPng;
  if (bytes.rfind("\xff\xd8\xff", 0) == 0) return ImageEncoding::kJpeg;
  return InvalidArgumentError(path + " is neither a PNG nor a JPEG file");
}

// `wanted` distinct unordered pairs of [0, n) (all of them when fewer), each in random order.
// Raw engine output reduced by modulo, not std::uniform_int_distribution, whose results differ
// between standard libraries: the same seed must give the same job everywhere.
std::vector<std::pair<uint64_t, uint64_t>> SamplePairIndexes(uint64_t n, uint64_t wanted,
                                                             uint64_t seed) {
  const uint64_t distinct = n * (n - 1) / 2;
  wanted = std::min(wanted, distinct);
  std::mt19937_64 rng(seed);
  std::vector<std::pair<uint64_t, uint64_t>> pairs;
  auto oriented = [&rng](uint64_t a, uint64_t b) {
    return rng() % 2 == 0 ? std::pair{a, b} : std::pair{b, a};
  };
  if (wanted * 2 > distinct) {
    // Most pairs are wanted: rejection sampling would spin, so shuffle the full list instead.
    for (uint64_t a = 0; a < n; ++a) {
      for (uint64_t b = a + 1; b < n; ++b) pairs.emplace_back(a, b);
    }
    for (uint64_t i = 0; i < wanted; ++i) {
      std::swap(pairs[i], pairs[i + rng() % (distinct - i)]);
      pairs[i] = oriented(pairs[i].first, pairs[i].second);
    }
    pairs.resize(wanted);
    return pairs;
  }
  std::set<std::pair<uint64_t, uint64_t>> seen;
  while (pairs.size() < wanted) {
    const uint64_t a = rng() % n, b = rng() % n;
    if (a == b || !seen.insert({std::min(a, b), std::max(a, b)}).second) continue;
    pairs.push_back(oriented(a, b));
  }
  return pairs;
}

}  // namespace

const std::map<std::string, std::string>& DefaultGoals() {
  static const auto* goals = new std::map<std::string, std::string>{
      {"CartPole-v1", "balance the brown pole on the black cart to be upright"},
      {"softgym_RopeFlattenEasy", "straighten the blue rope"},
      {"softgym_PassWater",
       "move the container that holds water as close to the red circle as possible without "
       "spilling"},
      {"softgym_ClothFoldDiagonal",
       "fold the cloth diagonally from top left corner to bottom right corner"},
      {"combat_spider", "combat a spider"},
      {"milk_cow", "milk a cow"},
      {"shear_sheep", "shear a sheep"},
      {"hunt_cow", "hunt a cow"},
  };
  return *goals;
}

StatusOr<std::map<std::string, std::string>> ReadGoalsFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) return NotFoundError("--goals-file: cannot read " + path);
  std::map<std::string, std::string> goals;
  std::string line;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    const std::string trimmed = Trim(line);
    if (trimmed.empty() || trimmed[0] == '#') continue;
    const size_t tab = line.find('\t');
    const std::string task = tab == std::string::npos ? "" : Trim(line.substr(0, tab));
    const std::string goal = tab == std::string::npos ? "" : Trim(line.substr(tab + 1));
    if (task.empty() || goal.empty()) {
      return InvalidArgumentError("--goals-file " + path + ":" + std::to_string(number) +
                                  ": expected task<TAB>goal");
    }
    goals[task] = goal;
  }
  return goals;
}

StatusOr<std::vector<BatchItem>> ReadPairFolder(const PairFolderOptions& options) {
  std::error_code error;
  const fs::path root = fs::weakly_canonical(fs::path(options.dir), error);
  if (error || !fs::is_directory(root, error)) {
    return NotFoundError("dataset folder " + options.dir + " does not exist");
  }
  StatusOr<std::vector<std::string>> available = ListTasks(root);
  if (!available.ok()) return available.status();
  std::vector<std::string> tasks = options.tasks.empty() ? *available : options.tasks;
  for (const std::string& task : tasks) {
    if (std::find(available->begin(), available->end(), task) == available->end()) {
      return InvalidArgumentError("--tasks: no task \"" + task + "\" in " + root.string());
    }
  }
  std::sort(tasks.begin(), tasks.end());
  tasks.erase(std::unique(tasks.begin(), tasks.end()), tasks.end());
  std::vector<BatchItem> items;
  for (const std::string& task : tasks) {
    StatusOr<std::string> goal = GoalOf(task, options);
    if (!goal.ok()) return goal.status();
    StatusOr<std::vector<BatchItem>> task_items = ReadTask(root, task, *goal);
    if (!task_items.ok()) return task_items.status();
    items.insert(items.end(), std::make_move_iterator(task_items->begin()),
                 std::make_move_iterator(task_items->end()));
  }
  return items;
}

StatusOr<std::vector<BatchItem>> SampleFramePairs(storage::Database& reward_db,
                                                  const FramePairOptions& options) {
  StatusOr<storage::Session> session = reward_db.sessions().Get(options.session_id);
  if (!session.ok()) return session.status();
  StatusOr<std::vector<storage::FrameSummary>> frames =
      reward_db.frames().ListForSession(options.session_id);
  if (!frames.ok()) return frames.status();
  const uint64_t n = frames->size();
  if (n < 2) {
    return FailedPreconditionError("session " + options.session_id + " has " + std::to_string(n) +
                                   " stored frames; a pair needs two");
  }
  std::vector<BatchItem> items;
  for (const auto& [a, b] :
       SamplePairIndexes(n, static_cast<uint64_t>(options.pairs), options.seed)) {
    const storage::FrameSummary& first = (*frames)[a];
    const storage::FrameSummary& second = (*frames)[b];
    BatchItem item;
    item.key =
        options.session_id + "/" + std::to_string(first.id) + "-" + std::to_string(second.id);
    item.task = options.session_id;
    item.goal = options.goal.empty() ? session->goal : options.goal;
    item.first_ref = kFrameRefPrefix + std::to_string(first.id);
    item.second_ref = kFrameRefPrefix + std::to_string(second.id);
    item.ground_truth_first = first.ground_truth;
    item.ground_truth_second = second.ground_truth;
    if (first.ground_truth && second.ground_truth) {
      item.truth = *second.ground_truth > *first.ground_truth ? 1 : 0;
    }
    items.push_back(std::move(item));
  }
  return items;
}

ImageView LoadedImage::view() const {
  ImageView view;
  view.encoding = encoding;
  view.data = reinterpret_cast<const uint8_t*>(bytes.data());
  view.size = bytes.size();
  view.width = width;
  view.height = height;
  return view;
}

StatusOr<LoadedImage> ImageLoader::Load(const std::string& ref) const {
  if (ref.rfind(kFrameRefPrefix, 0) == 0) return LoadFrame(ref);
  std::ifstream in(ref, std::ios::binary);
  if (!in) return NotFoundError("cannot read image " + ref);
  std::ostringstream bytes;
  bytes << in.rdbuf();
  LoadedImage image;
  image.bytes = std::move(bytes).str();
  StatusOr<ImageEncoding> encoding = SniffEncoding(image.bytes, ref);
  if (!encoding.ok()) return encoding.status();
  image.encoding = *encoding;
  return image;
}

StatusOr<LoadedImage> ImageLoader::LoadFrame(const std::string& ref) const {
  if (reward_db_ == nullptr) {
    return FailedPreconditionError("image " + ref + " names a frame, but no --from-db is open");
  }
  const std::string id_text = ref.substr(sizeof(kFrameRefPrefix) - 1);
  if (!AllDigits(id_text) || id_text.size() > 18) {
    return InvalidArgumentError("bad frame reference \"" + ref + "\"");
  }
  StatusOr<storage::StoredFrame> stored = reward_db_->frames().Get(std::stoll(id_text));
  if (!stored.ok()) return stored.status();
  LoadedImage image;
  image.encoding = FromStorage(stored->frame.encoding);
  image.bytes = std::move(stored->frame.data);
  image.width = static_cast<uint32_t>(stored->frame.width);
  image.height = static_cast<uint32_t>(stored->frame.height);
  image.ground_truth = stored->frame.ground_truth;
  return image;
}

}  // namespace ar3l::labeler

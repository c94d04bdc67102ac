#include "tests/storage/test_support.h"

#include <stdlib.h>

#include <system_error>
#include <vector>

namespace ar3l::storage::testing {

TempDir::TempDir() {
  std::string pattern = (std::filesystem::temp_directory_path() / "ar3l-storage-XXXXXX").string();
  std::vector<char> buffer(pattern.begin(), pattern.end());
  buffer.push_back('\0');
  if (mkdtemp(buffer.data()) == nullptr) {
    ADD_FAILURE() << "mkdtemp failed for " << pattern;
    return;
  }
  path_ = buffer.data();
}

TempDir::~TempDir() {
  if (path_.empty()) return;
  std::error_code error;
  std::filesystem::remove_all(path_, error);
}

Frame MakeRawFrame(int seed, int width, int height) {
  Frame frame;
  frame.env_id = "env-" + std::to_string(seed % 4);
  frame.episode_id = "episode-" + std::to_string(seed / 4);
  frame.step = seed;
  frame.encoding = ImageEncoding::kRaw;
  frame.width = width;
  frame.height = height;
  frame.data.resize(static_cast<size_t>(width) * height * 3);
  for (size_t i = 0; i < frame.data.size(); ++i) {
    frame.data[i] = static_cast<char>((seed * 31 + static_cast<int>(i) * 7) & 0xff);
  }
  frame.ground_truth = seed * 0.5;
  return frame;
}

Frame MakePngFrame(int seed) {
  Frame frame;
  frame.env_id = "env-png";
  frame.episode_id = "episode-png";
  frame.step = seed;
  frame.encoding = ImageEncoding::kPng;
  frame.width = 84;
  frame.height = 84;
  frame.data =
      std::string("\x89PNG\r\n\x1a\n", 8) + std::string(1, '\0') + "seed" + std::to_string(seed);
  return frame;
}

LabelRecord MakeLabelRecord(int label) {
  LabelRecord record;
  record.label = label;
  record.source_backend = "scripted";
  record.model = "teacher-v1";
  record.prompt_style = "pairwise";
  record.raw_answer = "Image " + std::to_string(label == 1 ? 2 : 1) + " is closer to the goal.";
  record.latency_ms = 120;
  record.input_tokens = 512;
  record.output_tokens = 12;
  return record;
}

Session MakeSession(const std::string& id) {
  Session session;
  session.id = id;
  session.goal = "open the drawer";
  session.config = R"({"alpha":0.5,"k":16})";
  return session;
}

void ExpectSameFrame(const Frame& expected, const Frame& actual) {
  EXPECT_EQ(expected.env_id, actual.env_id);
  EXPECT_EQ(expected.episode_id, actual.episode_id);
  EXPECT_EQ(expected.step, actual.step);
  EXPECT_EQ(expected.encoding, actual.encoding);
  EXPECT_EQ(expected.width, actual.width);
  EXPECT_EQ(expected.height, actual.height);
  EXPECT_EQ(expected.data, actual.data);
  EXPECT_EQ(expected.ground_truth, actual.ground_truth);
}

void StorageTest::SetUp() {
  ASSERT_FALSE(temp_dir_.path().empty());
  db_path_ = temp_dir_.File("test.db");
  AR3L_ASSERT_OK_AND_ASSIGN(db_, Database::Open(db_path_, Options()));
}

std::unique_ptr<Database> StorageTest::OpenAgain(const DatabaseOptions& options) {
  StatusOr<std::unique_ptr<Database>> db = Database::Open(db_path_, options);
  EXPECT_TRUE(db.ok()) << db.status().ToString();
  return db.ok() ? std::move(db).value() : nullptr;
}

void StorageTest::CreateSession(const std::string& id) {
  AR3L_ASSERT_OK(db_->sessions().Create(MakeSession(id), 1000));
}

int64_t StorageTest::CreateQuery(const std::string& session_id, int seed, int64_t now_ms) {
  StatusOr<int64_t> id = db_->queries().CreateWithFrames(session_id, MakeRawFrame(2 * seed),
                                                         MakeRawFrame(2 * seed + 1), now_ms);
  EXPECT_TRUE(id.ok()) << id.status().ToString();
  return id.ok() ? *id : 0;
}

}  // namespace ar3l::storage::testing

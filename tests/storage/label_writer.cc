// storage_label_writer DB_PATH SESSION_ID [MAX_LABELS]
//
// Test helper for storage_durability_test: inserts inline labels one at a time and prints
// each label's id on stdout, flushed, only after the insert returned OK, i.e. after the
// commit. Whatever it printed was acknowledged and must survive a SIGKILL at any moment.
#include <cstdio>
#include <cstdlib>
#include <string>

#include "storage/database.h"

namespace {

using ar3l::storage::Database;
using ar3l::storage::Frame;
using ar3l::storage::ImageEncoding;
using ar3l::storage::LabelOutcome;
using ar3l::storage::LabelRecord;

constexpr int kSide = 32;  // 3 KiB frames: enough to span pages and WAL frames

Frame MakeFrame(int64_t seed) {
  Frame frame;
  frame.env_id = "env-" + std::to_string(seed % 8);
  frame.episode_id = "episode-" + std::to_string(seed / 100);
  frame.step = seed;
  frame.encoding = ImageEncoding::kRaw;
  frame.width = kSide;
  frame.height = kSide;
  frame.data.resize(kSide * kSide * 3);
  for (size_t i = 0; i < frame.data.size(); ++i) {
    frame.data[i] = static_cast<char>((seed + static_cast<int64_t>(i)) & 0xff);
  }
  frame.ground_truth = static_cast<double>(seed);
  return frame;
}

LabelRecord MakeRecord(int64_t seed) {
  LabelRecord record;
  record.label = static_cast<int>(seed % 3) - 1;
  record.source_backend = "scripted";
  record.model = "durability";
  record.raw_answer = "answer " + std::to_string(seed);
  return record;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: %s DB_PATH SESSION_ID [MAX_LABELS]\n", argv[0]);
    return 2;
  }
  const std::string session_id = argv[2];
  const long max_labels = argc > 3 ? std::strtol(argv[3], nullptr, 10) : 100000;
  ar3l::StatusOr<std::unique_ptr<Database>> db = Database::Open(argv[1]);
  if (!db.ok()) {
    std::fprintf(stderr, "open: %s\n", db.status().ToString().c_str());
    return 1;
  }
  for (long i = 0; i < max_labels; ++i) {
    ar3l::StatusOr<LabelOutcome> outcome = (*db)->labels().InsertInline(
        session_id, MakeFrame(2 * i), MakeFrame(2 * i + 1), MakeRecord(i), i);
    if (!outcome.ok()) {
      std::fprintf(stderr, "insert: %s\n", outcome.status().ToString().c_str());
      return 1;
    }
    if (outcome->kind != LabelOutcome::Kind::kAccepted) {
      std::fprintf(stderr, "insert rejected: %s\n", outcome->reason.c_str());
      return 1;
    }
    std::printf("%lld\n", static_cast<long long>(outcome->label_id));
    std::fflush(stdout);
  }
  return 0;
}

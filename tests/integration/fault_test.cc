// Faults from outside the protocol against the real ar3l-reward-server binary: a second
// server on the same database, and the database's files turning unwritable underneath a
// running server.
#include <gtest/gtest.h>
#include <signal.h>

#include <chrono>
#include <cstdlib>
#include <fstream>
#include <random>
#include <string>

#include "clients/cpp/reward_client.h"
#include "storage/database.h"
#include "tests/client/server_process.h"
#include "tests/client/test_frames.h"

namespace ar3l::testing {
namespace {

using client::RewardClient;
using Clock = std::chrono::steady_clock;

std::unique_ptr<RewardClient> ConnectTo(const ServerProcess& server) {
  auto client = RewardClient::Connect(server.address());
  EXPECT_TRUE(client.ok());
  return client.ok() ? std::make_unique<RewardClient>(std::move(*client)) : nullptr;
}

bool CreateRingSession(RewardClient& client, const std::string& id) {
  v1::SessionConfig config;
  config.set_goal(kRingGoal);
  config.set_seed(3);
  return client.CreateSession(id, config).ok();
}

// Two servers on one file both served and both trained the same sessions; the second must
// now refuse to start, at once, naming the first.
TEST(FaultTest, ASecondServerOnTheSameDatabaseExitsNamingTheFirst) {
  ServerProcess first;
  ASSERT_TRUE(first.Start());
  auto client = ConnectTo(first);
  ASSERT_TRUE(client && CreateRingSession(*client, "owned"));

  ServerProcessOptions options;
  options.db_path = first.db_path();
  options.start_timeout = std::chrono::seconds(30);
  ServerProcess second(options);
  const auto started = Clock::now();
  EXPECT_FALSE(second.Start());
  EXPECT_LT(Clock::now() - started, std::chrono::seconds(10)) << "it waited for the lock";
  const std::string log = second.ReadLog();
  EXPECT_NE(log.find("is in use by ar3l-reward-server pid " + std::to_string(first.pid())),
            std::string::npos)
      << log;

  // The first one is untouched, and once it has stopped the file can be opened again.
  EXPECT_TRUE(client->GetSession("owned").ok());
  EXPECT_EQ(first.Stop(), 0) << first.ReadLog();
  ASSERT_TRUE(second.Start());
  auto again = ConnectTo(second);
  ASSERT_TRUE(again);
  EXPECT_TRUE(again->GetSession("owned").ok());
}

// The lock dies with its holder: a SIGKILLed server leaves no stale lock behind.
TEST(FaultTest, AKilledServerLeavesNoStaleLock) {
  ServerProcess server;
  ASSERT_TRUE(server.Start());
  server.Kill();
  ASSERT_TRUE(server.Start()) << server.ReadLog();
}

// `chattr +i` on the database's files while the server runs: SQLite's next touch of its
// mapped WAL index (the -shm file) was a SIGBUS that killed the server. It must end in a
// clean exit naming the file, never a signal.
TEST(FaultTest, DatabaseFilesTurningImmutableEndInACleanExitNotASignal) {
  ServerProcess server;
  ASSERT_TRUE(server.Start());
  auto client = ConnectTo(server);
  ASSERT_TRUE(client && CreateRingSession(*client, "before"));
  ASSERT_TRUE(client->ComputeRewards("before", {RingObservation("e", "p", 0, 3)}).ok());

  const std::string files =
      server.db_path() + " " + server.db_path() + "-wal " + server.db_path() + "-shm";
  if (std::system(("chattr +i " + files + " 2>/dev/null").c_str()) != 0) {
    GTEST_SKIP() << "chattr +i is not available here (needs root and a file system with "
                    "immutable files): "
                 << files;
  }
  struct Unfreeze {  // whatever happens, the temp directory must stay removable
    std::string files;
    ~Unfreeze() { [[maybe_unused]] int rc = std::system(("chattr -i " + files).c_str()); }
  } unfreeze{files};

  // Writes can no longer succeed; the call must fail rather than claim success.
  EXPECT_FALSE(CreateRingSession(*client, "after"));
  for (int step = 1; step < 5; ++step) {
    [[maybe_unused]] auto reward =
        client->ComputeRewards("before", {RingObservation("e", "p", step, 3)});
  }
  const int code = server.Stop(std::chrono::seconds(20));
  EXPECT_NE(code, 128 + SIGBUS) << server.ReadLog();
  EXPECT_TRUE(code == 0 || code == 74) << code << "\n" << server.ReadLog();
  if (code == 74) {
    const std::string log = server.ReadLog();
    EXPECT_NE(log.find("\"event\":\"mapped_file_fault\",\"file\":\"" + server.db_path() + "-shm"),
              std::string::npos)
        << log;
  }
}

// VmRSS of a process in MiB.
double RssMiB(pid_t pid) {
  std::ifstream status("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(status, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;
  }
  return 0;
}

// A restart used to decode every label's frames into the trainer (42 KB per label at 84 x 84:
// 20k labels were 1.2 GB RSS and 10.8 s). Now the labels come back as ids and their frames
// are read when a minibatch draws them: 3,000 labels of incompressible frames must not show
// in the restarted server's RSS (they would be 121 MiB of pixels alone), and training on
// them still works.
TEST(FaultTest, ARestartWithThousandsOfLabelsKeepsTheirFramesOnDisk) {
  ServerProcess server;
  ASSERT_TRUE(server.Start());
  {
    auto client = ConnectTo(server);
    ASSERT_TRUE(client && CreateRingSession(*client, "many"));
  }
  const double fresh_rss = RssMiB(server.pid());
  ASSERT_EQ(server.Stop(), 0) << server.ReadLog();
  {
    auto db = storage::Database::Open(server.db_path());
    ASSERT_TRUE(db.ok()) << db.status().ToString();
    std::mt19937 rng(3);
    for (int batch = 0; batch < 6; ++batch) {
      std::vector<storage::InlineLabel> labels(500);
      for (auto& label : labels) {
        label.session_id = "many";
        for (storage::Frame* frame : {&label.first, &label.second}) {
          frame->env_id = "e";
          frame->episode_id = "p";
          frame->encoding = storage::ImageEncoding::kRaw;
          frame->width = frame->height = 84;
          frame->data.resize(84 * 84 * 3);
          for (char& c : frame->data) c = static_cast<char>(rng());
        }
        label.record.label = static_cast<int>(rng() % 2);
        label.record.source_backend = "test";
      }
      auto stored = (*db)->labels().InsertInlineBatch(labels, 0);
      ASSERT_TRUE(stored.ok()) << stored.status().ToString();
    }
  }
  ASSERT_TRUE(server.Start());
  const double restored_rss = RssMiB(server.pid());
  EXPECT_LT(restored_rss - fresh_rss, 60.0)
      << "RSS " << fresh_rss << " MiB fresh, " << restored_rss << " MiB with 3,000 labels";
  auto client = ConnectTo(server);
  ASSERT_TRUE(client);
  auto info = client->GetModelInfo("many");
  ASSERT_TRUE(info.ok()) << info.error().ToString();
  EXPECT_EQ(info->labels_total(), 3000u);
  auto trained = client->Train("many", 2);
  ASSERT_TRUE(trained.ok()) << trained.error().ToString();
  // The session's audit set (10% by default) is held out of training and measures the version.
  EXPECT_GT(trained->metrics().audit_pairs(), 0u);
  EXPECT_EQ(trained->metrics().labels_used() + trained->metrics().audit_pairs(), 3000u);
  EXPECT_EQ(server.Stop(), 0) << server.ReadLog();
}

}  // namespace
}  // namespace ar3l::testing

#include "services/reward/engine/session_manager.h"

#include <gtest/gtest.h>
#include <sqlite3.h>

#include <filesystem>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "services/reward/engine/stored_frames.h"
#include "tests/support/synthetic_frames.h"

namespace ar3l::reward {
namespace {

namespace fs = std::filesystem;

class SessionManagerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("ar3l-manager-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    Reopen();
  }
  void TearDown() override {
    manager_.reset();
    db_.reset();
    fs::remove_all(dir_);
  }
  void Reopen() {
    manager_.reset();
    db_.reset();
    auto db = storage::Database::Open((dir_ / "ar3l.db").string());
    ASSERT_TRUE(db.ok());
    db_ = std::move(*db);
    auto manager = SessionManager::Open(db_.get(), EngineLimits{}, nullptr);
    ASSERT_TRUE(manager.ok()) << manager.status().ToString();
    manager_ = std::move(*manager);
  }
  static SessionSettings Settings() {
    SessionSettings s;
    s.goal = "balance the brown pole on the black cart to be upright";
    return s;
  }
  static storage::Frame PngFrame(int position) {
    auto png = EncodeRgb(ar3l::testing::RenderRingWorld(position, 64), ImageEncoding::kPng);
    storage::Frame frame;
    frame.env_id = "offline";
    frame.episode_id = "0";
    frame.encoding = storage::ImageEncoding::kPng;
    frame.data = *png;
    return frame;
  }
  static storage::InlineLabel Inline(const std::string& session, int label) {
    storage::InlineLabel pair;
    pair.session_id = session;
    pair.first = PngFrame(0);
    pair.second = PngFrame(1);
    pair.record.label = label;
    pair.record.source_backend = "batch";
    return pair;
  }

  fs::path dir_;
  std::unique_ptr<storage::Database> db_;
  std::unique_ptr<SessionManager> manager_;
};

TEST_F(SessionManagerTest, CreateGetListDelete) {
  auto named = manager_->Create("cartpole", Settings());
  ASSERT_TRUE(named.ok()) << named.status().ToString();
  auto generated = manager_->Create("", Settings());
  ASSERT_TRUE(generated.ok());
  EXPECT_EQ((*generated)->id().rfind("s-", 0), 0u);
  EXPECT_EQ(manager_->Create("cartpole", Settings()).status().code(), StatusCode::kAlreadyExists);
  EXPECT_EQ(manager_->Create("bad id!", Settings()).status().code(), StatusCode::kInvalidArgument);
  SessionSettings no_goal = Settings();
  no_goal.goal.clear();
  EXPECT_EQ(manager_->Create("x", no_goal).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(manager_->List().size(), 2u);
  EXPECT_TRUE(manager_->Get("cartpole").ok());
  EXPECT_EQ(manager_->Get("nope").status().code(), StatusCode::kNotFound);
  EXPECT_TRUE(manager_->Delete("cartpole").ok());
  EXPECT_EQ(manager_->Delete("cartpole").code(), StatusCode::kNotFound);
  EXPECT_EQ(manager_->List().size(), 1u);
  EXPECT_EQ(db_->sessions().Get("cartpole").status().code(), StatusCode::kNotFound);
}

TEST_F(SessionManagerTest, SessionsAndLabelsComeBackAfterARestart) {
  SessionSettings settings = Settings();
  settings.rule.k = 4;
  settings.rule.alpha = 0.25f;
  ASSERT_TRUE(manager_->Create("keep", settings).ok());
  auto outcomes = manager_->Ingest({Inline("keep", 1), Inline("keep", 0)});
  ASSERT_TRUE(outcomes.ok());
  ASSERT_TRUE((*manager_->Get("keep"))->TrainNow(3).ok());
  Reopen();
  auto session = manager_->Get("keep");
  ASSERT_TRUE(session.ok());
  EXPECT_EQ((*session)->settings().rule.k, 4u);
  EXPECT_FLOAT_EQ((*session)->settings().rule.alpha, 0.25f);
  EXPECT_EQ((*session)->models()->version(), 1u);
  EXPECT_EQ((*session)->counters().labels_loaded, 2u);
}

TEST_F(SessionManagerTest, IngestGivesPerItemOutcomes) {
  ASSERT_TRUE(manager_->Create("s", Settings()).ok());
  storage::InlineLabel broken = Inline("s", 1);
  broken.second.data = "not a png";
  storage::QueryLabel unknown_query;
  unknown_query.query_id = 999;
  unknown_query.record.label = 1;
  auto outcomes = manager_->Ingest(
      {Inline("s", 1), Inline("missing", 1), broken, Inline("s", 2), unknown_query});
  ASSERT_TRUE(outcomes.ok()) << outcomes.status().ToString();
  using Kind = storage::LabelOutcome::Kind;
  ASSERT_EQ(outcomes->size(), 5u);
  EXPECT_EQ((*outcomes)[0].kind, Kind::kAccepted);
  EXPECT_EQ((*outcomes)[1].kind, Kind::kRejected);
  EXPECT_NE((*outcomes)[1].reason.find("missing"), std::string::npos) << (*outcomes)[1].reason;
  EXPECT_EQ((*outcomes)[2].kind, Kind::kRejected);
  EXPECT_NE((*outcomes)[2].reason.find("inline_pair.second"), std::string::npos)
      << (*outcomes)[2].reason;
  EXPECT_EQ((*outcomes)[3].kind, Kind::kRejected);  // label 2
  EXPECT_EQ((*outcomes)[4].kind, Kind::kRejected);  // unknown query
  EXPECT_EQ(*db_->labels().CountForSession("s"), 1);
}

TEST_F(SessionManagerTest, LeaseChecksTheSession) {
  EXPECT_EQ(manager_->Lease(std::string("nope"), 5, 1000, "l").status().code(),
            StatusCode::kNotFound);
  auto any = manager_->Lease(std::nullopt, 5, 1000, "l");
  ASSERT_TRUE(any.ok());
  EXPECT_TRUE(any->empty());
}

TEST_F(SessionManagerTest, ExpiredLeasesReturnToPendingWithoutAnotherLease) {
  ASSERT_TRUE(manager_->Create("s", Settings()).ok());
  ASSERT_TRUE(db_->queries().CreateWithFrames("s", PngFrame(0), PngFrame(3), SystemNowMs()).ok());
  auto leased = manager_->Lease(std::string("s"), 5, /*lease_ms=*/1, "dies");
  ASSERT_TRUE(leased.ok());
  ASSERT_EQ(leased->size(), 1u);
  bool back = false;
  for (int i = 0; i < 60 && !back; ++i) {  // the sweeper runs about once a second
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    back = db_->queries().CountByStatus("s")->pending == 1;
  }
  EXPECT_TRUE(back);
  EXPECT_EQ(db_->queries().Get((*leased)[0].query.id)->attempts, 1);
}

TEST_F(SessionManagerTest, SeedsAndSizesOfTheWholeUint64RangeSurviveARestart) {
  // Valid CreateSession values (the proto fields are uint64) that the stored text once could
  // not be read back from: the restart failed for every session of the database.
  SessionSettings top = Settings();
  top.model.seed = ~uint64_t{0};
  top.replay_bytes = ~uint64_t{0};
  SessionSettings half = Settings();
  half.model.seed = uint64_t{1} << 63;
  ASSERT_TRUE(manager_->Create("top", top).ok());
  ASSERT_TRUE(manager_->Create("half", half).ok());
  ASSERT_NO_FATAL_FAILURE(Reopen());
  ASSERT_TRUE(manager_->Get("top").ok()) << manager_->Get("top").status().ToString();
  EXPECT_EQ((*manager_->Get("top"))->settings().model.seed, ~uint64_t{0});
  EXPECT_EQ((*manager_->Get("top"))->settings().replay_bytes, ~uint64_t{0});
  ASSERT_TRUE(manager_->Get("half").ok()) << manager_->Get("half").status().ToString();
  EXPECT_EQ((*manager_->Get("half"))->settings().model.seed, uint64_t{1} << 63);
}

TEST(SessionSettingsTest, FromTextParsesEveryFieldStrictly) {
  SessionSettings settings;
  settings.goal = "reach the goal";
  const std::string text = settings.ToText();
  ASSERT_TRUE(SessionSettings::FromText(text).ok());
  // `key=value` replaced in the stored text.
  auto with = [&](const std::string& key, const std::string& value) {
    std::string out = text;
    const size_t start = out.find("\n" + key + "=") + 1;
    return out.replace(start, out.find('\n', start) - start, key + "=" + value);
  };
  for (const auto& [key, value] : std::vector<std::pair<std::string, std::string>>{
           {"k", "16.5"},                             // truncated to 16 before
           {"k", "4294967312"},                       // 2^32 + 16: wrapped to 16 before
           {"replay_episodes", "-1"},                 // wrapped to 2^32 - 1 before
           {"replay_bytes", "18446744073709551616"},  // 2^64
           {"replay_bytes", "1e9"},
           {"alpha", "0.5x"},
           {"keep_checkpoints", "3 "}}) {
    const Status status = SessionSettings::FromText(with(key, value)).status();
    EXPECT_EQ(status.code(), StatusCode::kInvalidArgument) << key << "='" << value << "'";
    EXPECT_NE(status.message().find(key + "='" + value + "'"), std::string::npos)
        << status.message();
  }
}

// Replaces the stored config text of session `id` in the database file, as a damaged or
// hand-edited database would have it.
void SetStoredConfig(const fs::path& db_path, const std::string& id, const std::string& config) {
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(db_path.c_str(), &db), SQLITE_OK);
  sqlite3_stmt* stmt = nullptr;
  ASSERT_EQ(
      sqlite3_prepare_v2(db, "UPDATE sessions SET config = ?1 WHERE id = ?2", -1, &stmt, nullptr),
      SQLITE_OK)
      << sqlite3_errmsg(db);
  sqlite3_bind_text(stmt, 1, config.c_str(), -1, SQLITE_TRANSIENT);
  sqlite3_bind_text(stmt, 2, id.c_str(), -1, SQLITE_TRANSIENT);
  EXPECT_EQ(sqlite3_step(stmt), SQLITE_DONE) << sqlite3_errmsg(db);
  EXPECT_EQ(sqlite3_changes(db), 1);
  sqlite3_finalize(stmt);
  sqlite3_close(db);
}

TEST_F(SessionManagerTest, AnUnreadableStoredConfigLeavesTheOtherSessionsServing) {
  ASSERT_TRUE(manager_->Create("good", Settings()).ok());
  ASSERT_TRUE(manager_->Create("bad", Settings()).ok());
  manager_.reset();
  db_.reset();
  std::string broken = Settings().ToText();
  const size_t k = broken.find("\nk=") + 1;
  broken.replace(k, broken.find('\n', k) - k, "k=sixteen");
  SetStoredConfig(dir_ / "ar3l.db", "bad", broken);
  ASSERT_NO_FATAL_FAILURE(Reopen());  // the server starts

  // The readable session is served as before.
  auto good = manager_->Get("good");
  ASSERT_TRUE(good.ok()) << good.status().ToString();
  const storage::Frame frame = PngFrame(0);
  ObservationView obs;
  obs.env_id = "env";
  obs.episode_id = "ep";
  obs.frame = ViewOf(frame);
  const auto rewards = (*good)->ComputeRewards({obs});
  ASSERT_EQ(rewards.size(), 1u);
  EXPECT_TRUE(rewards[0].ok()) << rewards[0].status().ToString();
  auto ingested = manager_->Ingest({Inline("good", 1), Inline("bad", 1)});
  ASSERT_TRUE(ingested.ok()) << ingested.status().ToString();
  EXPECT_EQ((*ingested)[0].kind, storage::LabelOutcome::Kind::kAccepted) << (*ingested)[0].reason;
  ASSERT_EQ(manager_->List().size(), 1u);
  EXPECT_EQ(manager_->List()[0]->id(), "good");

  // The unreadable one is reported, with its reason, wherever it is asked for.
  const auto unavailable = manager_->Unavailable();
  ASSERT_EQ(unavailable.size(), 1u);
  ASSERT_EQ(unavailable.count("bad"), 1u);
  const Status bad = manager_->Get("bad").status();
  EXPECT_EQ(bad.code(), StatusCode::kDataLoss) << bad.ToString();
  EXPECT_NE(bad.message().find("session bad: stored config unreadable"), std::string::npos)
      << bad.message();
  EXPECT_NE(bad.message().find("k='sixteen'"), std::string::npos) << bad.message();
  EXPECT_EQ(unavailable.at("bad").ToString(), bad.ToString());
  EXPECT_EQ((*ingested)[1].kind, storage::LabelOutcome::Kind::kRejected);
  EXPECT_NE((*ingested)[1].reason.find("stored config unreadable"), std::string::npos)
      << (*ingested)[1].reason;
  EXPECT_EQ(manager_->Lease(std::string("bad"), 5, 1000, "l").status().code(),
            StatusCode::kDataLoss);
  EXPECT_EQ(manager_->Create("bad", Settings()).status().code(), StatusCode::kAlreadyExists);

  // It stays stored (nothing is lost by restarting) until it is deleted.
  ASSERT_NO_FATAL_FAILURE(Reopen());
  EXPECT_EQ(manager_->Get("bad").status().code(), StatusCode::kDataLoss);
  EXPECT_TRUE(manager_->Get("good").ok());
  EXPECT_TRUE(manager_->Delete("bad").ok());
  EXPECT_EQ(manager_->Get("bad").status().code(), StatusCode::kNotFound);
  EXPECT_EQ(db_->sessions().Get("bad").status().code(), StatusCode::kNotFound);
  EXPECT_TRUE(manager_->Unavailable().empty());
  EXPECT_TRUE(manager_->Create("bad", Settings()).ok());
}

}  // namespace
}  // namespace ar3l::reward

namespace ar3l::reward {
namespace {

class PersonLabelsTest : public SessionManagerTest {};

TEST_F(PersonLabelsTest, OverruleReplacesTheLabelInTrainingAndIsCounted) {
  SessionSettings settings = Settings();
  settings.audit_fraction = 0;  // every label trains
  ASSERT_TRUE(manager_->Create("s", settings).ok());
  ASSERT_TRUE(manager_->Create("other", Settings()).ok());
  auto q = db_->queries().CreateWithFrames("s", PngFrame(0), PngFrame(3), SystemNowMs());
  ASSERT_TRUE(q.ok());
  storage::LabelRecord vlm;
  vlm.label = 1;
  vlm.source_backend = "scripted";
  auto ingested = manager_->Ingest({storage::QueryLabel{*q, vlm}});
  ASSERT_TRUE(ingested.ok());
  // Not the other session's query, and not a label for a labelled one.
  EXPECT_EQ(manager_->LabelByPerson("other", *q, 0, true, "inspector").status().code(),
            StatusCode::kNotFound);
  EXPECT_EQ(manager_->LabelByPerson("s", *q, 0, false, "inspector").status().code(),
            StatusCode::kFailedPrecondition);
  auto overrule = manager_->LabelByPerson("s", *q, 0, true, "inspector");
  ASSERT_TRUE(overrule.ok()) << overrule.status().ToString();
  EXPECT_EQ(overrule->record.source_backend, "human");

  auto session = manager_->Get("s");
  ASSERT_TRUE(session.ok());
  ASSERT_TRUE((*session)->TrainNow(1, nullptr).ok());
  const SessionCounters c = (*session)->counters();
  EXPECT_EQ(c.labels_stored, 2u);  // the VLM's label and the overrule
  EXPECT_EQ(c.labels_human, 1u);
  EXPECT_EQ(c.labels_loaded, 1u);  // one pair: the overrule replaced its label
  EXPECT_EQ(c.labels_overruled, 1u);
  EXPECT_EQ((*session)->Timeline().size(), 1u);
  EXPECT_EQ((*session)->Timeline().back().labels_loaded, 1u);
}

}  // namespace
}  // namespace ar3l::reward

#include "services/reward/engine/session_manager.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <thread>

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
  EXPECT_NE((*outcomes)[2].reason.find("labels[2].second"), std::string::npos)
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

}  // namespace
}  // namespace ar3l::reward

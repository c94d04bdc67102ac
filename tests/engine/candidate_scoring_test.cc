// The scores behind the active query strategies on constructed encoder outputs: the pair the
// absolute members disagree on most has the highest disagreement, a pair the members agree is
// a toss-up has the highest entropy, and rows out of range are refused.
#include "services/reward/engine/candidate_scoring.h"

#include <gtest/gtest.h>

namespace ar3l::reward {
namespace {

TEST(CandidateScoringTest, ConstructedMembersRankPairsAsTheStrategiesSay) {
  ModelConfig config;
  config.input_width = config.input_height = 48;
  config.ensemble_size = 3;
  auto models = RewardModels::Create(config);
  ASSERT_TRUE(models.ok()) << models.status().ToString();
  EncodedFrames encoded;
  encoded.count = 4;
  encoded.embedding_width = (*models)->embedding_width();
  // One embedding for every frame: the relative term is the same for every pair, so the
  // ranking below comes from the absolute members alone.
  encoded.embeddings.assign(size_t(encoded.count) * encoded.embedding_width, 0.25f);
  encoded.absolute_members = {
      0.0f,  0.0f, 0.0f,  // frame 0
      0.5f,  0.5f, 0.5f,  // frame 1: every member says "better than 0" by the same margin
      -0.9f, 0.0f, 0.9f,  // frame 2: the members disagree about it
      0.0f,  0.0f, 0.0f,  // frame 3: every member says "the same as 0"
  };
  encoded.absolute.assign(4, 0.0f);
  encoded.absolute_std.assign(4, 0.0f);
  const std::vector<CandidatePair> pairs = {{0, 1}, {0, 2}, {0, 3}};
  auto scores = ScoreCandidatePairs(**models, encoded, pairs);
  ASSERT_TRUE(scores.ok()) << scores.status().ToString();
  ASSERT_EQ(scores->size(), 3u);
  const CandidateScores& agree = (*scores)[0];
  const CandidateScores& disagree = (*scores)[1];
  const CandidateScores& toss_up = (*scores)[2];
  EXPECT_GT(disagree.disagreement, agree.disagreement + 0.01);
  EXPECT_DOUBLE_EQ(agree.disagreement, toss_up.disagreement);  // no absolute variance in either
  EXPECT_GT(toss_up.entropy, agree.entropy);  // P = 0.5 exactly vs sigmoid(0.5) = 0.62
  for (const CandidateScores& s : *scores) {
    EXPECT_GE(s.disagreement, 0.0);
    EXPECT_LE(s.disagreement, 0.25);
    EXPECT_GE(s.entropy, 0.0);
    EXPECT_LE(s.entropy, 1.0);
  }

  auto bad = ScoreCandidatePairs(**models, encoded, {{0, 4}});
  EXPECT_EQ(bad.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(bad.status().message().find("pairs[0] row 4"), std::string::npos)
      << bad.status().message();
}

}  // namespace
}  // namespace ar3l::reward

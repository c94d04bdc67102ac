#include "services/reward/engine/query_sampler.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <random>
#include <set>
#include <unordered_map>
#include <utility>
#include <vector>

#include "common/mutex.h"
#include "services/reward/engine/candidate_scoring.h"
#include "services/reward/engine/frame_intake.h"
#include "services/reward/engine/replay_buffer.h"
#include "services/reward/engine/stored_frames.h"

namespace ar3l::reward {
namespace {

constexpr int kSampleAttempts = 8;
// Active queries scored per encoder pass: at most 2 * 16 * query_candidates frames (320 at the
// default 10; 27 MB of floats at 84 x 84), however many queries a round owes.
constexpr uint64_t kActiveQueriesPerPass = 16;

class ReplayQuerySampler : public QuerySampler {
 public:
  ReplayQuerySampler(std::string session_id, const SessionSettings& settings, storage::Database* db,
                     DecodeLimits decode, UnixMsClock clock, const ModelSnapshot* models,
                     ComputePool* pool)
      : session_id_(std::move(session_id)),
        settings_(settings),
        db_(db),
        decode_(decode),
        clock_(std::move(clock)),
        models_(models),
        pool_(pool),
        replay_(settings.replay_episodes, settings.replay_bytes),
        keep_rng_(settings.model.seed * 31 + 1),
        pair_rng_(settings.model.seed * 31 + 2) {}

  void Admit(const ObservationView& obs, const RewardValues& rewards,
             const uint8_t* model_rgb) override;
  Status SampleQueries(uint64_t pairs) override;
  void AddCounters(SessionCounters* counters) const override;

 private:
  // A candidate pair's frames, copied out of the replay buffer.
  struct Candidates {
    std::vector<ReplayFrame> frames;
    std::vector<CandidatePair> pairs;  // rows of `frames`
  };
  // Up to `pairs` uniform queries.
  Status SampleUniform(uint64_t pairs);
  // Up to `pairs` queries, the best-scoring of pairs * query_candidates candidates scored in
  // one encoder pass.
  Status SampleActive(uint64_t pairs);
  // One uniform pair of distinct, not byte-identical frames; false when 8 attempts found none
  // (too few distinct frames held).
  bool DrawPair(ReplayFrame* first, ReplayFrame* second);
  // Up to `count` such pairs (fewer when attempts run out), each frame copied once.
  Candidates DrawCandidates(uint64_t count);
  // The candidates' scores by the current snapshot (the strategy's score per pair), or an error.
  StatusOr<std::vector<double>> Score(const Candidates& candidates);
  Status WriteQuery(ReplayFrame first, ReplayFrame second,
                    const storage::QuerySelection& selection);
  // Both frames of a query as the VLM will see them (shrunk to query_image_max_side); false
  // when one cannot be re-encoded.
  bool ToQueryFrames(ReplayFrame& first, ReplayFrame& second, std::vector<storage::Frame>* out);
  ImageEncoding QueryEncoding() const {
    return settings_.query_image_jpeg ? ImageEncoding::kJpeg : ImageEncoding::kPng;
  }

  const std::string session_id_;
  const SessionSettings settings_;
  storage::Database* const db_;
  const DecodeLimits decode_;
  const UnixMsClock clock_;
  const ModelSnapshot* const models_;
  ComputePool* const pool_;
  std::atomic<uint64_t> queries_sampled_{0}, queries_sampled_active_{0};
  std::atomic<uint64_t> candidates_scored_{0}, scoring_ns_{0};

  mutable Mutex mu_;
  ReplayBuffer replay_ AR3L_GUARDED_BY(mu_);
  std::mt19937_64 keep_rng_ AR3L_GUARDED_BY(mu_);  // Admit's draws
  std::mt19937_64 pair_rng_ AR3L_GUARDED_BY(mu_);  // SampleQueries' draws
};

void ReplayQuerySampler::Admit(const ObservationView& obs, const RewardValues&,
                               const uint8_t* model_rgb) {
  {
    MutexLock lock(&mu_);
    if (std::uniform_real_distribution<double>(0, 1)(keep_rng_) >= settings_.replay_keep_fraction) {
      return;
    }
  }
  ReplayFrame frame;
  frame.env_id = std::string(obs.env_id);
  frame.episode_id = std::string(obs.episode_id);
  frame.step = obs.step;
  frame.ground_truth = obs.ground_truth;
  if (obs.frame.encoding == ImageEncoding::kRawRgb8) {
    // Raw frames are compressed once, already as and at the size the VLM will see them (a PNG
    // of a 256x256 render costs ~1.4 ms here, a JPEG ~0.3 ms: replay_keep_fraction bounds it).
    const cv::Mat rgb(static_cast<int>(obs.frame.height), static_cast<int>(obs.frame.width),
                      CV_8UC3, const_cast<uint8_t*>(obs.frame.data));
    const ImageEncoding encoding = QueryEncoding();
    auto encoded = EncodeRgb(rgb, encoding, static_cast<int>(settings_.query_image_jpeg_quality),
                             settings_.query_image_max_side);
    if (!encoded.ok()) return;
    frame.encoding = encoding;
    frame.data = std::move(*encoded);
  } else {
    frame.encoding = obs.frame.encoding;  // already compressed: kept as sent
    frame.data.assign(reinterpret_cast<const char*>(obs.frame.data), obs.frame.size);
  }
  auto size = ProbeImageSize(reinterpret_cast<const uint8_t*>(frame.data.data()), frame.data.size(),
                             frame.encoding);
  if (!size.ok()) return;
  frame.width = size->width;
  frame.height = size->height;
  if (model_rgb != nullptr && settings_.query_strategy != QueryStrategy::kUniform) {
    // 6.9 KB at 48 x 48, 21 KB at 84 x 84: decoding the compressed frame again for every
    // candidate draw cost the worker more than the encoders did (RingWorld, 256 x 256 PNGs).
    frame.model_rgb.assign(reinterpret_cast<const char*>(model_rgb),
                           3ull * settings_.model.input_width * settings_.model.input_height);
  }
  MutexLock lock(&mu_);
  replay_.Add(std::move(frame));
}

Status ReplayQuerySampler::SampleQueries(uint64_t pairs) {
  uint64_t active = 0;
  if (settings_.query_strategy != QueryStrategy::kUniform) {
    MutexLock lock(&mu_);
    std::uniform_real_distribution<double> share(0, 1);
    for (uint64_t p = 0; p < pairs; ++p) {
      if (share(pair_rng_) >= settings_.query_uniform_share) ++active;
    }
  }
  AR3L_RETURN_IF_ERROR(SampleUniform(pairs - active));
  if (models_ == nullptr) return SampleUniform(active);  // no models to score with
  for (uint64_t done = 0; done < active; done += kActiveQueriesPerPass) {
    AR3L_RETURN_IF_ERROR(SampleActive(std::min(kActiveQueriesPerPass, active - done)));
  }
  return Status::Ok();
}

bool ReplayQuerySampler::DrawPair(ReplayFrame* first, ReplayFrame* second) {
  for (int attempt = 0; attempt < kSampleAttempts; ++attempt) {
    {
      MutexLock lock(&mu_);
      const ReplayFrame* x = replay_.SampleUniform(pair_rng_);
      const ReplayFrame* y = replay_.SampleUniform(pair_rng_);
      if (x == nullptr || x == y) continue;
      // At 8 bits per channel, an L2 distance below 1e-3 on [0, 1] pixels means identical
      // pixels (one level of one channel is already 0.0039), so identical bytes of what the
      // VLM would see is the test, with no decoding on this path.
      if (x->data == y->data) continue;
      *first = *x;
      *second = *y;
    }
    return true;
  }
  return false;
}

Status ReplayQuerySampler::SampleUniform(uint64_t pairs) {
  for (uint64_t p = 0; p < pairs; ++p) {
    ReplayFrame first, second;
    if (!DrawPair(&first, &second)) continue;
    AR3L_RETURN_IF_ERROR(WriteQuery(std::move(first), std::move(second), {}));
  }
  return Status::Ok();
}

ReplayQuerySampler::Candidates ReplayQuerySampler::DrawCandidates(uint64_t count) {
  Candidates out;
  std::unordered_map<const ReplayFrame*, int> row_of;  // a frame drawn twice is encoded once
  MutexLock lock(&mu_);
  auto row = [&](const ReplayFrame* frame) {
    auto [it, added] = row_of.emplace(frame, static_cast<int>(out.frames.size()));
    if (added) out.frames.push_back(*frame);
    return it->second;
  };
  for (uint64_t c = 0; c < count; ++c) {
    for (int attempt = 0; attempt < kSampleAttempts; ++attempt) {
      const ReplayFrame* x = replay_.SampleUniform(pair_rng_);
      const ReplayFrame* y = replay_.SampleUniform(pair_rng_);
      if (x == nullptr || x == y || x->data == y->data) continue;
      const int first = row(x);  // sequenced: the first frame's row is assigned first
      out.pairs.push_back({first, row(y)});
      break;
    }
  }
  return out;
}

StatusOr<std::vector<double>> ReplayQuerySampler::Score(const Candidates& candidates) {
  const std::shared_ptr<const RewardModels> snapshot = models_->Load();
  const ModelConfig& mc = snapshot->config();
  const size_t floats = size_t(snapshot->frame_floats());
  const size_t rgb_bytes = 3ull * mc.input_width * mc.input_height;
  std::vector<const uint8_t*> kept;
  for (const ReplayFrame& f : candidates.frames) {
    if (f.model_rgb.size() != rgb_bytes) break;
    kept.push_back(reinterpret_cast<const uint8_t*>(f.model_rgb.data()));
  }
  std::vector<float> pixels;
  if (kept.size() == candidates.frames.size()) {
    pixels = EncoderInput(kept.data(), kept.size(), mc, pool_, ComputePool::Priority::kBackground);
  } else {  // frames admitted without their model-size copy: decoded here
    pixels.resize(candidates.frames.size() * floats);
    for (size_t i = 0; i < candidates.frames.size(); ++i) {
      const ReplayFrame& f = candidates.frames[i];
      const ImageView view{f.encoding, reinterpret_cast<const uint8_t*>(f.data.data()),
                           f.data.size(), f.width, f.height};
      AR3L_RETURN_IF_ERROR(
          PrepareFrame(view, decode_, mc.input_width, mc.input_height, pixels.data() + i * floats));
    }
  }
  AR3L_ASSIGN_OR_RETURN(
      std::unique_ptr<EncoderPass> pass,
      snapshot->StartEncode(pixels.data(), static_cast<int>(candidates.frames.size()), pool_,
                            ComputePool::Priority::kBackground));
  pass->Help();
  AR3L_ASSIGN_OR_RETURN(EncodedFrames encoded, pass->Finish());
  AR3L_ASSIGN_OR_RETURN(std::vector<CandidateScores> scores,
                        ScoreCandidatePairs(*snapshot, encoded, candidates.pairs));
  std::vector<double> out;
  out.reserve(scores.size());
  for (const CandidateScores& s : scores) {
    out.push_back(settings_.query_strategy == QueryStrategy::kEntropy ? s.entropy : s.disagreement);
  }
  return out;
}

Status ReplayQuerySampler::SampleActive(uint64_t pairs) {
  if (pairs == 0) return Status::Ok();
  const auto started = std::chrono::steady_clock::now();
  Candidates candidates = DrawCandidates(pairs * settings_.query_candidates);
  if (candidates.pairs.empty()) return Status::Ok();
  auto scores = Score(candidates);
  scoring_ns_ += static_cast<uint64_t>(std::chrono::duration_cast<std::chrono::nanoseconds>(
                                           std::chrono::steady_clock::now() - started)
                                           .count());
  // A frame kept in the buffer that no longer decodes cannot be shown to the VLM either.
  AR3L_RETURN_IF_ERROR(scores.status());
  candidates_scored_ += candidates.pairs.size();
  // Highest score first; ties in draw order, so the choice is deterministic per seed.
  std::vector<size_t> order(candidates.pairs.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::stable_sort(order.begin(), order.end(),
                   [&](size_t a, size_t b) { return (*scores)[a] > (*scores)[b]; });
  std::set<std::pair<int, int>> written;  // a pair drawn twice (in either order) is asked once
  const storage::QuerySelection selection_base{QueryStrategyName(settings_.query_strategy), {}};
  for (size_t i : order) {
    if (written.size() == pairs) break;
    const CandidatePair& pair = candidates.pairs[i];
    if (!written.insert({std::min(pair.first, pair.second), std::max(pair.first, pair.second)})
             .second) {
      continue;
    }
    storage::QuerySelection selection = selection_base;
    selection.score = (*scores)[i];
    AR3L_RETURN_IF_ERROR(
        WriteQuery(candidates.frames[pair.first], candidates.frames[pair.second], selection));
    ++queries_sampled_active_;
  }
  return Status::Ok();
}

Status ReplayQuerySampler::WriteQuery(ReplayFrame first, ReplayFrame second,
                                      const storage::QuerySelection& selection) {
  std::vector<storage::Frame> frames;
  if (!ToQueryFrames(first, second, &frames)) return Status::Ok();  // cannot be re-encoded
  auto query =
      db_->queries().CreateWithFrames(session_id_, frames[0], frames[1], clock_(), selection);
  if (!query.ok()) return query.status();
  ++queries_sampled_;
  return Status::Ok();
}

bool ReplayQuerySampler::ToQueryFrames(ReplayFrame& first, ReplayFrame& second,
                                       std::vector<storage::Frame>* out) {
  for (ReplayFrame* f : {&first, &second}) {
    storage::Frame frame{f->env_id,
                         f->episode_id,
                         static_cast<int64_t>(f->step),
                         ToStorage(f->encoding),
                         static_cast<int>(f->width),
                         static_cast<int>(f->height),
                         std::move(f->data),
                         f->ground_truth};
    const uint32_t max_side = settings_.query_image_max_side;
    if (max_side != 0 && std::max(f->width, f->height) > max_side) {  // shrink for the VLM
      auto rgb = DecodeRgb(ViewOf(frame), decode_);
      if (!rgb.ok()) return false;
      const ImageEncoding encoding = QueryEncoding();
      auto encoded =
          EncodeRgb(*rgb, encoding, static_cast<int>(settings_.query_image_jpeg_quality), max_side);
      if (!encoded.ok()) return false;
      auto size = ProbeImageSize(reinterpret_cast<const uint8_t*>(encoded->data()), encoded->size(),
                                 encoding);
      if (!size.ok()) return false;
      frame.encoding = ToStorage(encoding);
      frame.data = std::move(*encoded);
      frame.width = static_cast<int>(size->width);
      frame.height = static_cast<int>(size->height);
    }
    out->push_back(std::move(frame));
  }
  return true;
}

void ReplayQuerySampler::AddCounters(SessionCounters* c) const {
  c->queries_sampled = queries_sampled_.load();
  c->queries_sampled_active = queries_sampled_active_.load();
  c->query_candidates_scored = candidates_scored_.load();
  c->query_scoring_seconds = double(scoring_ns_.load()) * 1e-9;
  MutexLock lock(&mu_);
  c->replay_frames = replay_.frame_count();
  c->replay_episodes = replay_.episode_count();
  c->replay_bytes = replay_.bytes();
}

}  // namespace

std::unique_ptr<QuerySampler> NewReplayQuerySampler(std::string session_id,
                                                    const SessionSettings& settings,
                                                    storage::Database* db, DecodeLimits decode,
                                                    UnixMsClock clock, const ModelSnapshot* models,
                                                    ComputePool* pool) {
  return std::make_unique<ReplayQuerySampler>(std::move(session_id), settings, db, decode,
                                              std::move(clock), models, pool);
}

}  // namespace ar3l::reward

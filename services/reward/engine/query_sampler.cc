#include "services/reward/engine/query_sampler.h"

#include <algorithm>
#include <atomic>
#include <random>
#include <utility>
#include <vector>

#include "common/mutex.h"
#include "services/reward/engine/replay_buffer.h"
#include "services/reward/engine/stored_frames.h"

namespace ar3l::reward {
namespace {

constexpr int kSampleAttempts = 8;

class UniformQuerySampler : public QuerySampler {
 public:
  UniformQuerySampler(std::string session_id, const SessionSettings& settings,
                      storage::Database* db, DecodeLimits decode, UnixMsClock clock)
      : session_id_(std::move(session_id)),
        settings_(settings),
        db_(db),
        decode_(decode),
        clock_(std::move(clock)),
        replay_(settings.replay_episodes, settings.replay_bytes),
        keep_rng_(settings.model.seed * 31 + 1),
        pair_rng_(settings.model.seed * 31 + 2) {}

  void Admit(const ObservationView& obs, const RewardValues& rewards) override;
  Status SampleQueries(uint64_t pairs) override;
  void AddCounters(SessionCounters* counters) const override;

 private:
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
  std::atomic<uint64_t> queries_sampled_{0};

  mutable Mutex mu_;
  ReplayBuffer replay_ AR3L_GUARDED_BY(mu_);
  std::mt19937_64 keep_rng_ AR3L_GUARDED_BY(mu_);  // Admit's draws
  std::mt19937_64 pair_rng_ AR3L_GUARDED_BY(mu_);  // SampleQueries' draws
};

void UniformQuerySampler::Admit(const ObservationView& obs, const RewardValues&) {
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
  MutexLock lock(&mu_);
  replay_.Add(std::move(frame));
}

Status UniformQuerySampler::SampleQueries(uint64_t pairs) {
  for (uint64_t p = 0; p < pairs; ++p) {
    for (int attempt = 0; attempt < kSampleAttempts; ++attempt) {
      ReplayFrame first, second;
      {
        MutexLock lock(&mu_);
        const ReplayFrame* x = replay_.SampleUniform(pair_rng_);
        const ReplayFrame* y = replay_.SampleUniform(pair_rng_);
        if (x == nullptr || x == y) continue;
        first = *x;
        second = *y;
      }
      // At 8 bits per channel, an L2 distance below 1e-3 on [0, 1] pixels means identical
      // pixels (one level of one channel is already 0.0039), so identical bytes of what the
      // VLM would see is the test, with no decoding on this path.
      if (first.data == second.data) continue;
      std::vector<storage::Frame> frames;
      if (!ToQueryFrames(first, second, &frames)) continue;
      auto query = db_->queries().CreateWithFrames(session_id_, frames[0], frames[1], clock_());
      if (!query.ok()) return query.status();
      ++queries_sampled_;
      break;
    }
  }
  return Status::Ok();
}

bool UniformQuerySampler::ToQueryFrames(ReplayFrame& first, ReplayFrame& second,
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

void UniformQuerySampler::AddCounters(SessionCounters* c) const {
  c->queries_sampled = queries_sampled_.load();
  MutexLock lock(&mu_);
  c->replay_frames = replay_.frame_count();
  c->replay_episodes = replay_.episode_count();
  c->replay_bytes = replay_.bytes();
}

}  // namespace

std::unique_ptr<QuerySampler> NewUniformQuerySampler(std::string session_id,
                                                     const SessionSettings& settings,
                                                     storage::Database* db, DecodeLimits decode,
                                                     UnixMsClock clock) {
  return std::make_unique<UniformQuerySampler>(std::move(session_id), settings, db, decode,
                                               std::move(clock));
}

}  // namespace ar3l::reward

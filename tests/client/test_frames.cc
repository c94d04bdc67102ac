#include "tests/client/test_frames.h"

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "clients/cpp/observation.h"
#include "tests/support/synthetic_frames.h"

namespace ar3l::testing {

v1::Observation RingObservation(const std::string& env_id, const std::string& episode_id,
                                uint64_t step, int position) {
  const cv::Mat frame = RenderRingWorld(position, kFrameSize);
  return client::ObservationBuilder(env_id)
      .Episode(episode_id)
      .Step(step)
      .RawRgb8(frame.data, kFrameSize, kFrameSize)
      .GroundTruth(position)
      .Build();
}

std::string RingPng(int position) {
  cv::Mat bgr;
  cv::cvtColor(RenderRingWorld(position, kFrameSize), bgr, cv::COLOR_RGB2BGR);
  std::vector<uchar> png;
  cv::imencode(".png", bgr, png);
  return std::string(png.begin(), png.end());
}

RingEnvs::RingEnvs(int count, unsigned seed) : positions_(count), rng_(seed) {
  std::uniform_int_distribution<int> start(0, kRingPositions - 1);
  for (int& position : positions_) position = start(rng_);
}

std::vector<v1::Observation> RingEnvs::Step() {
  std::vector<v1::Observation> batch;
  std::uniform_int_distribution<int> move(-1, 1);
  for (size_t env = 0; env < positions_.size(); ++env) {
    batch.push_back(RingObservation(std::to_string(env), "episode-0", step_, positions_[env]));
    positions_[env] = (positions_[env] + move(rng_) + kRingPositions) % kRingPositions;
  }
  ++step_;
  return batch;
}

}  // namespace ar3l::testing

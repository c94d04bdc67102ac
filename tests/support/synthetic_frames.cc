#include "tests/support/synthetic_frames.h"

#include <cmath>
#include <opencv2/imgproc.hpp>
#include <random>
#include <stdexcept>

#include "common/image.h"

namespace ar3l::testing {

cv::Mat RenderBar(double quality, int size, unsigned seed) {
  cv::Mat image(size, size, CV_8UC3, cv::Scalar(20, 20, 30));
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> coord(0, size - 1);
  for (int i = 0; i < 6; ++i) {  // small distractor dots
    cv::circle(image, {coord(rng), coord(rng)}, 2, cv::Scalar(80, 80, 200), cv::FILLED);
  }
  const int length = static_cast<int>(std::lround(quality * (size - 8)));
  cv::rectangle(image, {4, size / 2 - 6}, {4 + length, size / 2 + 6}, cv::Scalar(240, 240, 240),
                cv::FILLED);
  return image;
}

cv::Mat RenderRingWorld(int position, int size) {
  cv::Mat image(size, size, CV_8UC3, cv::Scalar(255, 255, 255));
  const cv::Point center(size / 2, size / 2);
  const int radius = size * 3 / 8;
  cv::circle(image, center, radius, cv::Scalar(150, 150, 150), std::max(2, size / 32));
  auto at = [&](int p, double r) {
    const double angle = 2.0 * M_PI * p / kRingPositions;
    return cv::Point(static_cast<int>(std::lround(center.x + r * std::sin(angle))),
                     static_cast<int>(std::lround(center.y - r * std::cos(angle))));
  };
  for (int p = 0; p < kRingPositions; ++p) {
    cv::line(image, at(p, radius * 0.85), at(p, radius * 1.15), cv::Scalar(90, 90, 90), 2);
  }
  cv::circle(image, at(position, radius), size / 14, cv::Scalar(255, 140, 0), cv::FILLED);  // RGB
  return image;
}

int RingWorldLabel(int first, int second) {
  const int ahead = ((second - first) % kRingPositions + kRingPositions) % kRingPositions;
  return (ahead > 0 && ahead < kRingPositions / 2) ? 1 : 0;
}

std::vector<float> RandomFrames(int count, int floats, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  std::vector<float> frames(size_t(count) * floats);
  for (float& v : frames) v = u(rng);
  return frames;
}

std::vector<float> ToModelInput(const cv::Mat& rgb, int width, int height) {
  std::vector<float> out(3 * size_t(width) * height);
  const Status status = RgbToChwFloat(rgb, width, height, out.data());
  if (!status.ok()) throw std::runtime_error(status.ToString());
  return out;
}

}  // namespace ar3l::testing

// Frames with a known ground truth for learning tests: rendered scenes whose quality (or
// position) is a known number, and scripted labels from those numbers.
#pragma once

#include <opencv2/core.hpp>
#include <vector>

namespace ar3l::testing {

// A horizontal bar whose length is `quality` (0..1) of the width, on a dark background with a
// little seeded clutter so frames are not trivially separable by one pixel.
cv::Mat RenderBar(double quality, int size, unsigned seed);

// RingWorld (paper Figure 2): 12 positions on a ring, grey ring with tick marks, orange agent
// disc at `position` (0 at the top, increasing clockwise).
constexpr int kRingPositions = 12;
cv::Mat RenderRingWorld(int position, int size = 256);

// Label "second is clockwise-ahead of first by less than half a turn" (1) or not (0).
int RingWorldLabel(int first, int second);

// `count` frames of `floats` uniform random values in [0, 1] (model inputs with no content).
std::vector<float> RandomFrames(int count, int floats, unsigned seed);

// [3, H, W] floats in [0, 1] at the model input size, through the production image path.
std::vector<float> ToModelInput(const cv::Mat& rgb, int width, int height);

}  // namespace ar3l::testing

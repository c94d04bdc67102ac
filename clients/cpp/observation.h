// Frames and observations to send to ComputeRewards / StreamRewards, built from what a
// trainer has at hand: raw RGB8 pixels (HWC, as gymnasium's render() returns them) or an
// encoded PNG/JPEG file. The client never decodes or validates pixels: a bad frame comes back
// as that observation's per-item error.
#pragma once

#include <cstdint>
#include <string>

#include "ar3l/v1/common.pb.h"

namespace ar3l::client {

// A RAW_RGB8 image from `height * width * 3` bytes, row-major HWC without row padding
// (copied).
v1::Image RawRgb8Image(const uint8_t* rgb, uint32_t width, uint32_t height);
v1::Image RawRgb8Image(std::string rgb, uint32_t width, uint32_t height);

// A PNG or JPEG image; the encoding is taken from the file's signature (anything else is
// sent as ENCODING_UNSPECIFIED, which the server rejects for that item). `width` and
// `height` are optional (0 = not given); when given they must match the file.
v1::Image EncodedImage(std::string file, uint32_t width = 0, uint32_t height = 0);

// Builds one observation:
//   v1::Observation obs = ObservationBuilder("env-3").Episode("ep-17").Step(t)
//                             .RawRgb8(pixels, 84, 84).GroundTruth(position).Build();
class ObservationBuilder {
 public:
  explicit ObservationBuilder(std::string env_id);

  ObservationBuilder& Episode(std::string episode_id);
  ObservationBuilder& Step(uint64_t step);
  ObservationBuilder& RawRgb8(const uint8_t* rgb, uint32_t width, uint32_t height);
  ObservationBuilder& RawRgb8(std::string rgb, uint32_t width, uint32_t height);
  ObservationBuilder& Encoded(std::string png_or_jpeg);
  ObservationBuilder& Frame(v1::Image image);
  // Only the scripted teacher and accuracy reports use it, never the reward models.
  ObservationBuilder& GroundTruth(double score);
  // Kept by the server for statistics only.
  ObservationBuilder& EnvReward(double reward);

  v1::Observation Build() const& { return observation_; }
  v1::Observation Build() && { return std::move(observation_); }

 private:
  v1::Observation observation_;
};

}  // namespace ar3l::client

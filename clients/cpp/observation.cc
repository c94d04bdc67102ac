#include "clients/cpp/observation.h"

#include <utility>

namespace ar3l::client {
namespace {

bool StartsWith(const std::string& data, const char* magic, size_t size) {
  return data.size() >= size && data.compare(0, size, magic, size) == 0;
}

v1::Image::Encoding SniffEncoding(const std::string& file) {
  if (StartsWith(file, "\x89PNG\r\n\x1a\n", 8)) return v1::Image::PNG;
  if (StartsWith(file, "\xff\xd8\xff", 3)) return v1::Image::JPEG;
  return v1::Image::ENCODING_UNSPECIFIED;
}

}  // namespace

v1::Image RawRgb8Image(const uint8_t* rgb, uint32_t width, uint32_t height) {
  const size_t size = static_cast<size_t>(width) * height * 3;
  return RawRgb8Image(
      rgb == nullptr ? std::string() : std::string(reinterpret_cast<const char*>(rgb), size), width,
      height);
}

v1::Image RawRgb8Image(std::string rgb, uint32_t width, uint32_t height) {
  v1::Image image;
  image.set_encoding(v1::Image::RAW_RGB8);
  image.set_data(std::move(rgb));
  image.set_width(width);
  image.set_height(height);
  return image;
}

v1::Image EncodedImage(std::string file, uint32_t width, uint32_t height) {
  v1::Image image;
  image.set_encoding(SniffEncoding(file));
  image.set_data(std::move(file));
  image.set_width(width);
  image.set_height(height);
  return image;
}

ObservationBuilder::ObservationBuilder(std::string env_id) {
  observation_.set_env_id(std::move(env_id));
}

ObservationBuilder& ObservationBuilder::Episode(std::string episode_id) {
  observation_.set_episode_id(std::move(episode_id));
  return *this;
}

ObservationBuilder& ObservationBuilder::Step(uint64_t step) {
  observation_.set_step(step);
  return *this;
}

ObservationBuilder& ObservationBuilder::RawRgb8(const uint8_t* rgb, uint32_t width,
                                                uint32_t height) {
  return Frame(RawRgb8Image(rgb, width, height));
}

ObservationBuilder& ObservationBuilder::RawRgb8(std::string rgb, uint32_t width, uint32_t height) {
  return Frame(RawRgb8Image(std::move(rgb), width, height));
}

ObservationBuilder& ObservationBuilder::Encoded(std::string png_or_jpeg) {
  return Frame(EncodedImage(std::move(png_or_jpeg)));
}

ObservationBuilder& ObservationBuilder::Frame(v1::Image image) {
  *observation_.mutable_frame() = std::move(image);
  return *this;
}

ObservationBuilder& ObservationBuilder::GroundTruth(double score) {
  observation_.set_ground_truth(score);
  return *this;
}

ObservationBuilder& ObservationBuilder::EnvReward(double reward) {
  observation_.set_env_reward(reward);
  return *this;
}

}  // namespace ar3l::client

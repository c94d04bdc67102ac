#include "services/server_support/proto_image.h"

namespace ar3l {

StatusOr<ImageView> ViewOfProtoImage(const v1::Image& image, const std::string& where) {
  ImageView view;
  switch (image.encoding()) {
    case v1::Image::RAW_RGB8: view.encoding = ImageEncoding::kRawRgb8; break;
    case v1::Image::PNG: view.encoding = ImageEncoding::kPng; break;
    case v1::Image::JPEG: view.encoding = ImageEncoding::kJpeg; break;
    default: return InvalidArgumentError(where + ".encoding: must be RAW_RGB8, PNG or JPEG");
  }
  view.data = reinterpret_cast<const uint8_t*>(image.data().data());
  view.size = image.data().size();
  view.width = image.width();
  view.height = image.height();
  return view;
}

}  // namespace ar3l

// ar3l.v1.Image (the wire message) as an ImageView, for every front end that receives frames.
#pragma once

#include <string>

#include "ar3l/v1/common.pb.h"
#include "common/image.h"
#include "common/status.h"

namespace ar3l {

// A view into `image` (which must outlive it). INVALID_ARGUMENT naming `where` for an unset
// encoding; the bytes themselves are checked when decoded.
StatusOr<ImageView> ViewOfProtoImage(const v1::Image& image, const std::string& where);

}  // namespace ar3l

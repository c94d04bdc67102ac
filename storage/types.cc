#include "storage/types.h"

namespace ar3l::storage {

const char* ImageEncodingName(ImageEncoding encoding) {
  switch (encoding) {
    case ImageEncoding::kPng: return "png";
    case ImageEncoding::kJpeg: return "jpeg";
    case ImageEncoding::kRaw: return "raw";
  }
  return "unknown";
}

const char* QueryStatusName(QueryStatus status) {
  switch (status) {
    case QueryStatus::kPending: return "pending";
    case QueryStatus::kLeased: return "leased";
    case QueryStatus::kLabelled: return "labelled";
    case QueryStatus::kFailed: return "failed";
  }
  return "unknown";
}

}  // namespace ar3l::storage

# ar3l_common: what storage/ and services/ both stand on: error values (status.h), image
# probe/decode/resize/encode (image.h), base64 and SHA-256 (codec.h), JSON-line logs (log.h),
# the Prometheus registry (metrics.h), thread names (thread_name.h) and the command-line flags
# and config files of both binaries (flags.h, over CLI11). Nothing here knows gRPC, SQLite or
# LibTorch.
add_library(ar3l_common
  status.cc
  codec.cc
  log.cc
  image.cc
  metrics.cc
  flags.cc
)
target_include_directories(ar3l_common PUBLIC ${PROJECT_SOURCE_DIR})
find_package(OpenSSL REQUIRED)
find_package(CLI11 2.1 CONFIG REQUIRED)
target_link_libraries(ar3l_common PUBLIC ar3l_opencv PRIVATE OpenSSL::Crypto PNG::PNG JPEG::JPEG ZLIB::ZLIB
  CLI11::CLI11)
# log.cc: spdlog (Debian libspdlog-dev, with its fmt from libfmt-dev) compiled in header-only,
# both spdlog and fmt, so that the binaries need no libspdlog/libfmt at run time (nothing to add
# to scripts/runtime-packages.txt). Only log.cc includes spdlog; log.h does not.
find_package(spdlog CONFIG REQUIRED)
target_compile_definitions(ar3l_common PRIVATE SPDLOG_HEADER_ONLY SPDLOG_FMT_EXTERNAL)
target_link_libraries(ar3l_common PRIVATE fmt::fmt-header-only)

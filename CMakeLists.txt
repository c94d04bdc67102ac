cmake_minimum_required(VERSION 3.22)
project(ar3l VERSION 0.1.0 LANGUAGES C CXX)

# ---- toolchain and flags --------------------------------------------------------------------
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  set(CMAKE_C_COMPILER_LAUNCHER "${CCACHE_PROGRAM}")
  set(CMAKE_CXX_COMPILER_LAUNCHER "${CCACHE_PROGRAM}")
endif()

# AR3L_SANITIZE=address,undefined (or thread) builds everything with those sanitizers.
set(AR3L_SANITIZE "" CACHE STRING "Comma-separated -fsanitize= list, empty for none")
if(AR3L_SANITIZE)
  add_compile_options(-fsanitize=${AR3L_SANITIZE} -fno-omit-frame-pointer)
  add_link_options(-fsanitize=${AR3L_SANITIZE})
endif()

add_compile_options(-Wall -Wextra -Wno-unused-parameter)

# AR3L_THREAD_SAFETY=ON (clang) checks the AR3L_GUARDED_BY / AR3L_REQUIRES annotations
# (common/thread_annotations.h) as errors. `make thread-safety` builds the product's libraries
# and binaries so in build-tsa/; it is part of `make test`.
option(AR3L_THREAD_SAFETY "clang -Wthread-safety as errors" OFF)
if(AR3L_THREAD_SAFETY)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "AR3L_THREAD_SAFETY needs clang: configure with "
                        "-DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++")
  endif()
  add_compile_options(-Wthread-safety -Werror=thread-safety)
endif()

# AR3L_FUZZ=ON configures only the libFuzzer targets of tests/fuzz (clang; every library they
# use is compiled with -fsanitize=fuzzer-no-link,address,undefined, the targets are linked
# with -fsanitize=fuzzer,address,undefined; no LibTorch, GoogleTest or benchmark). `make fuzz`
# and `make test-fuzz` configure it in build-fuzz/; see tests/fuzz/README.md.
option(AR3L_FUZZ "Build only the fuzz targets of tests/fuzz (clang, ASan + UBSan)" OFF)
if(AR3L_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "AR3L_FUZZ needs clang (libFuzzer): configure with "
                        "-DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++")
  endif()
  if(AR3L_SANITIZE)
    message(FATAL_ERROR "AR3L_FUZZ brings its own sanitizers: leave AR3L_SANITIZE empty")
  endif()
  # -O1 and line tables: fast enough to fuzz, symbolized reports, a short build.
  add_compile_options(-O1 -gline-tables-only -fno-omit-frame-pointer
                      -fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined)
endif()

# ---- dependencies (all Debian packages, see scripts/packages.txt) ---------------------------
find_package(Threads REQUIRED)
# zlib: inflating a checkpoint's compressed metadata records (checkpoint_archive.cc).
find_package(ZLIB REQUIRED)
find_package(CURL REQUIRED)
if(NOT AR3L_FUZZ)
  find_package(Torch REQUIRED)
  find_package(SQLite3 REQUIRED)
  find_package(GTest REQUIRED)
  find_package(benchmark REQUIRED)
endif()
# PNG and JPEG frames are decoded with libpng and libjpeg directly (common/image.cc
# says why).
find_package(PNG REQUIRED)
find_package(JPEG REQUIRED)

# Debian splits OpenCV into per-module -dev packages; only the umbrella one ships a CMake
# config, so find the three modules we use directly.
find_path(OPENCV_INCLUDE_DIR opencv2/core.hpp PATH_SUFFIXES opencv4 REQUIRED)
foreach(module core imgproc imgcodecs)
  find_library(OPENCV_${module}_LIBRARY opencv_${module} REQUIRED)
endforeach()
add_library(ar3l_opencv INTERFACE)
target_include_directories(ar3l_opencv SYSTEM INTERFACE ${OPENCV_INCLUDE_DIR})
target_link_libraries(ar3l_opencv INTERFACE
  ${OPENCV_core_LIBRARY} ${OPENCV_imgproc_LIBRARY} ${OPENCV_imgcodecs_LIBRARY})

# The fuzz build: the wire code, the common room and the fuzz targets, which compile the
# Torch-free sources they need themselves.
enable_testing()
if(AR3L_FUZZ)
  add_subdirectory(proto EXCLUDE_FROM_ALL)
  add_subdirectory(common EXCLUDE_FROM_ALL)
  add_subdirectory(services/server_support EXCLUDE_FROM_ALL)
  add_subdirectory(tests/fuzz)
  return()
endif()

# LibTorch as one interface target; only the model translation units link it.
add_library(ar3l_torch INTERFACE)
target_link_libraries(ar3l_torch INTERFACE ${TORCH_LIBRARIES})
target_include_directories(ar3l_torch SYSTEM INTERFACE ${TORCH_INCLUDE_DIRS})

# Where the read-only shared datasets live (tests skip when absent).
set(AR3L_SHARED_DIR "${CMAKE_SOURCE_DIR}/../shared" CACHE PATH "Path of the shared/ folder")

# ---- the rooms --------------------------------------------------------------------------------
add_subdirectory(proto)
add_subdirectory(common)
add_subdirectory(storage)
add_subdirectory(services/server_support)
add_subdirectory(services/reward)
add_subdirectory(services/labeler)
add_subdirectory(clients/cpp)
add_subdirectory(tests)
add_subdirectory(bench)
add_subdirectory(examples)
add_subdirectory(tools)

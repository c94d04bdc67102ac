# Shared test helpers: synthetic frames with known ground truth, crafted checkpoints and peak
# memory, the paper's labelled pairs.
add_library(ar3l_test_support synthetic_frames.cc crafted_checkpoints.cc peak_memory.cc
  vlm_pairs.cc)
target_include_directories(ar3l_test_support PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_test_support PUBLIC ar3l_common PRIVATE ZLIB::ZLIB)

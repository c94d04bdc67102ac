// GoogleTest main for tests that run LibTorch: the same thread layout as the server
// (OpenBLAS single-threaded, LibTorch's pool on the cores), so tests measure what ships.
#include <gtest/gtest.h>

#include <thread>

#include "services/reward/reward_models.h"

int main(int argc, char** argv) {
  ar3l::reward::ConfigureComputeThreads(static_cast<int>(std::thread::hardware_concurrency()));
  ::testing::InitGoogleTest(&argc, argv);
  return RUN_ALL_TESTS();
}

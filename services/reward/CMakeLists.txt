# Reward models: networks, the dual rule, training and checkpoints. No gRPC in here.
# Torch-free pieces (config, rule, the checkpoint envelope) form their own library so that
# callers which only need them (the fuzz targets among them) do not link or compile against
# LibTorch.
add_library(ar3l_reward_rules
  checkpoint_envelope.cc
  model_config.cc
  dual_rule.cc
)
target_include_directories(ar3l_reward_rules PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_reward_rules PUBLIC ar3l_common)

# The only translation units that include LibTorch headers (and checkpoint_archive.cc, which
# checks checkpoints before LibTorch reads them).
add_library(ar3l_reward_models
  checkpoint_archive.cc
  comparison_heads.cc
  compute_pool.cc
  label_noise_filter.cc
  nn/encoders.cc
  nn/reward_nets.cc
  reward_models.cc
  trainer.cc
  training_frames.cc
)
target_include_directories(ar3l_reward_models PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_reward_models
  PUBLIC ar3l_reward_rules
  PRIVATE ar3l_torch ZLIB::ZLIB ${CMAKE_DL_LIBS})
add_subdirectory(engine)
add_subdirectory(server)
add_subdirectory(inspector)

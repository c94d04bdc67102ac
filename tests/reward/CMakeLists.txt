ar3l_add_test(reward_rule_tests
  SOURCES dual_rule_test.cc model_config_test.cc
  LIBS ar3l_reward_rules)

ar3l_add_test(reward_model_tests TORCH_MAIN
  SOURCES networks_test.cc checkpoint_test.cc trainer_test.cc compute_pool_test.cc
    noise_filter_test.cc
    pair_augmentation_test.cc
  LIBS ar3l_reward_models ar3l_torch ar3l_test_support)

ar3l_add_test(reward_learning_tests TORCH_MAIN
  SOURCES learning_test.cc precision_agreement_test.cc
  LIBS ar3l_reward_models ar3l_test_support)

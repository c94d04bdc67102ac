# Storage tests: every test uses real SQLite files in its own temporary directory.
add_library(ar3l_storage_test_support STATIC test_support.cc)
target_link_libraries(ar3l_storage_test_support PUBLIC ar3l_storage GTest::gtest)

ar3l_add_test(storage_test
  SOURCES
    bad_input_test.cc
    batch_labels_test.cc
    checkpoints_test.cc
    database_test.cc
    frames_test.cc
    human_labels_test.cc
    labels_test.cc
    queries_test.cc
    schema_test.cc
    sessions_test.cc
    vlm_cache_test.cc
  LIBS ar3l_storage_test_support ar3l_storage
)

# Inserts labels until killed, printing each acknowledged id (see durability_test.cc).
add_executable(storage_label_writer label_writer.cc)
target_link_libraries(storage_label_writer PRIVATE ar3l_storage)

ar3l_add_test(storage_durability_test
  SOURCES durability_test.cc
  LIBS ar3l_storage_test_support ar3l_storage
)
target_compile_definitions(storage_durability_test PRIVATE
  AR3L_STORAGE_LABEL_WRITER="$<TARGET_FILE:storage_label_writer>")
add_dependencies(storage_durability_test storage_label_writer)

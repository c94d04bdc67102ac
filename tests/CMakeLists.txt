include(GoogleTest)

# ar3l_add_test(name [TORCH_MAIN] SOURCES ... LIBS ...): one GoogleTest binary registered
# with CTest. TORCH_MAIN uses a main() that sets the compute thread layout first.
function(ar3l_add_test name)
  cmake_parse_arguments(ARG "TORCH_MAIN" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  if(ARG_TORCH_MAIN)
    target_sources(${name} PRIVATE ${PROJECT_SOURCE_DIR}/tests/support/compute_threads_main.cc)
    target_link_libraries(${name} PRIVATE ar3l_reward_models GTest::gtest)
  else()
    target_link_libraries(${name} PRIVATE GTest::gtest_main)
  endif()
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} GTest::gtest Threads::Threads)
  target_compile_definitions(${name} PRIVATE AR3L_SHARED_DIR="${AR3L_SHARED_DIR}")
  # LibTorch tests use every core: run them one at a time so they do not oversubscribe.
  set(serial FALSE)
  if(ARG_TORCH_MAIN)
    set(serial TRUE)
  endif()
  gtest_discover_tests(${name} TEST_PREFIX "${name}." DISCOVERY_TIMEOUT 60
                       PROPERTIES TIMEOUT 900 RUN_SERIAL ${serial})
endfunction()

add_subdirectory(support)
add_subdirectory(common)
add_subdirectory(storage)
add_subdirectory(reward)
add_subdirectory(proto)
add_subdirectory(engine)
add_subdirectory(client)
add_subdirectory(integration)
add_subdirectory(labeler)
add_subdirectory(docs)

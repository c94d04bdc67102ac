include(GoogleTest)

# ar3l_add_test(name SOURCES ... LIBS ...): one GoogleTest binary registered with CTest.
function(ar3l_add_test name)
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} GTest::gtest GTest::gtest_main Threads::Threads)
  target_compile_definitions(${name} PRIVATE AR3L_SHARED_DIR="${AR3L_SHARED_DIR}")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 900)
endfunction()

add_subdirectory(support)
add_subdirectory(common)
add_subdirectory(storage)
add_subdirectory(reward)

# The web inspector: its JSON API over the engine, its HTTP(S) server, and the page built in.
set(AR3L_INSPECTOR_ASSETS index.html app.js style.css)
set(AR3L_INSPECTOR_ASSET_PATHS ${AR3L_INSPECTOR_ASSETS})
list(TRANSFORM AR3L_INSPECTOR_ASSET_PATHS PREPEND ${CMAKE_CURRENT_SOURCE_DIR}/assets/)
add_custom_command(
  OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/embedded_assets.cc
  COMMAND ${CMAKE_COMMAND} -DDIR=${CMAKE_CURRENT_SOURCE_DIR}/assets
          -DOUT=${CMAKE_CURRENT_BINARY_DIR}/embedded_assets.cc
          "-DFILES=${AR3L_INSPECTOR_ASSETS}" -P ${CMAKE_CURRENT_SOURCE_DIR}/embed_assets.cmake
  DEPENDS ${AR3L_INSPECTOR_ASSET_PATHS} ${CMAKE_CURRENT_SOURCE_DIR}/embed_assets.cmake
  COMMENT "Embedding the inspector page"
  VERBATIM)

find_package(PkgConfig REQUIRED)
pkg_check_modules(CPP_HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)

add_library(ar3l_inspector
  inspector_api.cc
  inspector_server.cc
  ${CMAKE_CURRENT_BINARY_DIR}/embedded_assets.cc
)
target_include_directories(ar3l_inspector PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_inspector PUBLIC ar3l_reward_grpc ar3l_reward_engine PkgConfig::CPP_HTTPLIB)

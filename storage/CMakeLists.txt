# ar3l_storage: the only place AR3L's SQL lives (schema, migrations, typed repositories).
add_library(ar3l_storage
  batch_labels.cc
  checkpoints.cc
  database.cc
  database_lock.cc
  frames.cc
  internal/rows.cc
  internal/schema.cc
  internal/sqlite.cc
  labels.cc
  queries.cc
  sessions.cc
  types.cc
  vlm_cache.cc
)
target_include_directories(ar3l_storage PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ar3l_storage PUBLIC ar3l_common SQLite::SQLite3 Threads::Threads)

// The schema as an ordered list of migrations keyed by PRAGMA user_version.
#pragma once

#include <vector>

#include "common/status.h"
#include "storage/internal/sqlite.h"

namespace ar3l::storage::internal {

// 'AR3L' in PRAGMA application_id marks a file as ours.
inline constexpr int kApplicationId = 0x4152334C;

struct Migration {
  int version;  // user_version after this step; steps are numbered 1, 2, 3, ...
  const char* description;
  const char* sql;  // one or more statements
};

// Every migration this build knows, oldest first.
std::vector<Migration> Migrations();

// The user_version of a fully migrated database.
int LatestSchemaVersion();

// Brings the database to the last version in `migrations`, one transaction per step.
// FAILED_PRECONDITION when the file is newer than the list or is not an AR3L database.
Status Migrate(Connection& conn, const std::vector<Migration>& migrations);

}  // namespace ar3l::storage::internal

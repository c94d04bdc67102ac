#include "storage/vlm_cache.h"

#include "storage/internal/rows.h"
#include "storage/internal/shared_connection.h"

namespace ar3l::storage {
namespace {

Status ValidateKey(const std::string& key, const StorageLimits& limits) {
  if (key.empty()) return InvalidArgumentError("VLM cache key must not be empty");
  return internal::ValidateLength("VLM cache key", key, limits.max_text_bytes);
}

Status ValidateEntry(const VlmCacheEntry& entry, const StorageLimits& limits) {
  AR3L_RETURN_IF_ERROR(internal::ValidateLength("VLM answer", entry.answer, limits.max_text_bytes));
  AR3L_RETURN_IF_ERROR(internal::ValidateLength("VLM backend", entry.backend, limits.max_id_bytes));
  AR3L_RETURN_IF_ERROR(internal::ValidateLength("VLM model", entry.model, limits.max_id_bytes));
  if (entry.input_tokens < 0 || entry.output_tokens < 0) {
    return InvalidArgumentError("VLM token counts must be >= 0");
  }
  return Status::Ok();
}

}  // namespace

StatusOr<std::optional<VlmCacheEntry>> VlmCacheRepository::Get(const std::string& key) {
  AR3L_RETURN_IF_ERROR(ValidateKey(key, shared_.options().limits));
  internal::LockedConnection conn = shared_.Lock();
  // One statement both counts the hit and reads the entry.
  AR3L_ASSIGN_OR_RETURN(
      internal::Statement stmt,
      conn->Prepare("UPDATE vlm_cache SET hits = hits + 1 WHERE key = ?1 RETURNING answer, "
                    "backend, model, input_tokens, output_tokens, created_unix_ms, hits"));
  stmt.BindText(1, key);
  AR3L_ASSIGN_OR_RETURN(bool found, stmt.Step());
  if (!found) return std::optional<VlmCacheEntry>();
  VlmCacheEntry entry;
  entry.answer = stmt.ColumnText(0);
  entry.backend = stmt.ColumnText(1);
  entry.model = stmt.ColumnText(2);
  entry.input_tokens = stmt.ColumnInt64(3);
  entry.output_tokens = stmt.ColumnInt64(4);
  entry.created_unix_ms = stmt.ColumnInt64(5);
  entry.hits = stmt.ColumnInt64(6);
  // Step to the end so the UPDATE's implicit transaction commits here, not at reset.
  AR3L_RETURN_IF_ERROR(stmt.Run());
  return std::optional<VlmCacheEntry>(std::move(entry));
}

Status VlmCacheRepository::Put(const std::string& key, const VlmCacheEntry& entry, int64_t now_ms) {
  const StorageLimits& limits = shared_.options().limits;
  AR3L_RETURN_IF_ERROR(ValidateKey(key, limits));
  AR3L_RETURN_IF_ERROR(ValidateEntry(entry, limits));
  internal::LockedConnection conn = shared_.Lock();
  AR3L_ASSIGN_OR_RETURN(
      internal::Statement stmt,
      conn->Prepare("INSERT INTO vlm_cache (key, answer, backend, model, input_tokens, "
                    "output_tokens, created_unix_ms, hits) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, 0) "
                    "ON CONFLICT (key) DO UPDATE SET answer = excluded.answer, "
                    "backend = excluded.backend, model = excluded.model, "
                    "input_tokens = excluded.input_tokens, output_tokens = excluded.output_tokens, "
                    "created_unix_ms = excluded.created_unix_ms"));
  stmt.BindText(1, key)
      .BindText(2, entry.answer)
      .BindText(3, entry.backend)
      .BindText(4, entry.model)
      .BindInt64(5, entry.input_tokens)
      .BindInt64(6, entry.output_tokens)
      .BindInt64(7, now_ms);
  return stmt.Run();
}

}  // namespace ar3l::storage

// Input validation and the row <-> record code that several repositories share (frames are
// written by the frame, query and label repositories alike).
#pragma once

#include <cstdint>
#include <string>
#include <string_view>

#include "common/status.h"
#include "storage/internal/sqlite.h"
#include "storage/options.h"
#include "storage/types.h"

// Column lists for a table alias, in the order the Read*Columns functions below expect.
// clang-format off
#define AR3L_STORAGE_FRAME_COLUMNS(alias)                                             \
  alias ".id, " alias ".session_id, " alias ".env_id, " alias ".episode_id, "         \
  alias ".step, " alias ".encoding, " alias ".width, " alias ".height, "              \
  alias ".data, " alias ".size_bytes, " alias ".ground_truth, " alias ".created_unix_ms"
#define AR3L_STORAGE_QUERY_COLUMNS(alias)                                             \
  alias ".id, " alias ".session_id, " alias ".first_frame_id, "                       \
  alias ".second_frame_id, " alias ".status, " alias ".lease_deadline_unix_ms, "      \
  alias ".labeler_id, " alias ".attempts, " alias ".last_error, "                     \
  alias ".created_unix_ms, " alias ".updated_unix_ms, " alias ".selected_by, "        \
  alias ".selection_score"
#define AR3L_STORAGE_LABEL_COLUMNS(alias)                                             \
  alias ".id, " alias ".query_id, " alias ".session_id, " alias ".first_frame_id, "   \
  alias ".second_frame_id, " alias ".label, " alias ".source_backend, "               \
  alias ".model, " alias ".prompt_style, " alias ".raw_answer, " alias ".latency_ms, " \
  alias ".input_tokens, " alias ".output_tokens, " alias ".created_unix_ms, "       \
  alias ".overrules_label_id"
// clang-format on

namespace ar3l::storage::internal {

inline constexpr int kFrameColumnCount = 12;
inline constexpr int kQueryColumnCount = 13;
inline constexpr int kLabelColumnCount = 15;

// Non-empty and at most limits.max_id_bytes.
Status ValidateId(std::string_view what, const std::string& value, const StorageLimits& limits);
// At most `max_bytes`; empty allowed.
Status ValidateLength(std::string_view what, const std::string& value, size_t max_bytes);
Status ValidateSession(const Session& session, const StorageLimits& limits);
Status ValidateFrame(std::string_view what, const Frame& frame, const StorageLimits& limits);
Status ValidateLabelRecord(const LabelRecord& record, const StorageLimits& limits);

// NOT_FOUND unless the session exists.
Status RequireSession(Connection& conn, const std::string& session_id);

// Inserts a validated frame; NOT_FOUND when the session does not exist.
StatusOr<int64_t> InsertFrameRow(Connection& conn, const std::string& session_id,
                                 const Frame& frame, int64_t now_ms);
// One row by id; NOT_FOUND ("frame N not found", "query N not found", "label N not found").
StatusOr<StoredFrame> LoadFrame(Connection& conn, int64_t frame_id);
StatusOr<Query> LoadQuery(Connection& conn, int64_t query_id);
StatusOr<StoredLabel> LoadLabel(Connection& conn, int64_t label_id);

StatusOr<StoredFrame> ReadFrameColumns(const Statement& stmt, int first_column);
StatusOr<Query> ReadQueryColumns(const Statement& stmt, int first_column);
StoredLabel ReadLabelColumns(const Statement& stmt, int first_column);

}  // namespace ar3l::storage::internal

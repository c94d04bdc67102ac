#include "storage/frames.h"

#include "storage/internal/rows.h"
#include "storage/internal/shared_connection.h"

namespace ar3l::storage {

StatusOr<int64_t> FrameRepository::Insert(const std::string& session_id, const Frame& frame,
                                          int64_t now_ms) {
  AR3L_RETURN_IF_ERROR(internal::ValidateId("session id", session_id, shared_.options().limits));
  AR3L_RETURN_IF_ERROR(internal::ValidateFrame("frame", frame, shared_.options().limits));
  internal::LockedConnection conn = shared_.Lock();
  return internal::InsertFrameRow(*conn, session_id, frame, now_ms);
}

StatusOr<StoredFrame> FrameRepository::Get(int64_t frame_id) {
  internal::LockedConnection conn = shared_.Lock();
  return internal::LoadFrame(*conn, frame_id);
}

StatusOr<int64_t> FrameRepository::CountForSession(const std::string& session_id) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_RETURN_IF_ERROR(internal::RequireSession(*conn, session_id));
  AR3L_ASSIGN_OR_RETURN(internal::Statement stmt,
                        conn->Prepare("SELECT count(*) FROM frames WHERE session_id = ?1"));
  stmt.BindText(1, session_id);
  AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
  return has_row ? stmt.ColumnInt64(0) : 0;
}

StatusOr<std::vector<FrameSummary>> FrameRepository::ListForSession(const std::string& session_id) {
  internal::LockedConnection conn = shared_.Lock();
  AR3L_RETURN_IF_ERROR(internal::RequireSession(*conn, session_id));
  AR3L_ASSIGN_OR_RETURN(
      internal::Statement stmt,
      conn->Prepare("SELECT id, env_id, episode_id, step, ground_truth FROM frames "
                    "WHERE session_id = ?1 ORDER BY id"));
  stmt.BindText(1, session_id);
  std::vector<FrameSummary> frames;
  while (true) {
    AR3L_ASSIGN_OR_RETURN(bool has_row, stmt.Step());
    if (!has_row) break;
    FrameSummary frame;
    frame.id = stmt.ColumnInt64(0);
    frame.env_id = stmt.ColumnText(1);
    frame.episode_id = stmt.ColumnText(2);
    frame.step = stmt.ColumnInt64(3);
    frame.ground_truth = stmt.ColumnOptionalDouble(4);
    frames.push_back(std::move(frame));
  }
  return frames;
}

}  // namespace ar3l::storage

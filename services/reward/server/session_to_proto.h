// The conversions that read a live session or its models (so the engine and LibTorch): a
// session, its model info, checkpoints. Kept apart from convert.h, whose request and item
// conversions the fuzz build compiles without the engine.
#pragma once

#include <cstdint>
#include <optional>
#include <string>

#include "ar3l/v1/reward_service.pb.h"
#include "services/reward/engine/session.h"
#include "services/reward/reward_models.h"
#include "storage/types.h"

namespace ar3l::reward::server {

// A session as GetSession reports it; what storage holds (its creation time, its queries by
// status) is left unset when it could not be read.
void SessionToProto(const Session& session, std::optional<int64_t> created_unix_ms,
                    const std::optional<storage::QueryStatusCounts>& queries, v1::Session* out);
// The served model of a session; `labels` and `latest_checkpoint_version` (from storage)
// are left unset when not known.
void ModelInfoToProto(const Session& session, std::optional<int64_t> labels,
                      std::optional<int64_t> latest_checkpoint_version, v1::ModelInfo* out);
// A stored checkpoint; the serving models' `architecture`.
void CheckpointToProto(const storage::Checkpoint& stored, const std::string& architecture,
                       v1::Checkpoint* out);
// The serving models as a checkpoint: `data` is their serialized form.
void CheckpointToProto(const RewardModels& models, std::string data, int64_t created_unix_ms,
                       v1::Checkpoint* out);

}  // namespace ar3l::reward::server

#include "services/reward/server/session_to_proto.h"

#include <utility>

#include "services/reward/server/convert.h"

namespace ar3l::reward::server {

void SessionToProto(const Session& session, std::optional<int64_t> created_unix_ms,
                    const std::optional<storage::QueryStatusCounts>& queries, v1::Session* out) {
  out->set_id(session.id());
  *out->mutable_config() = SettingsToProto(session.settings());
  out->set_model_version(session.models()->version());
  if (created_unix_ms) out->set_created_unix_ms(*created_unix_ms);
  *out->mutable_counters() = CountersToProto(session.counters(), queries);
}

void ModelInfoToProto(const Session& session, std::optional<int64_t> labels,
                      std::optional<int64_t> latest_checkpoint_version, v1::ModelInfo* out) {
  const auto models = session.models();
  out->set_session_id(session.id());
  out->set_model_version(models->version());
  MetricsToProto(models->metrics(), out->mutable_metrics());
  if (labels) out->set_labels_total(static_cast<uint64_t>(*labels));
  if (latest_checkpoint_version) {
    out->set_latest_checkpoint_version(static_cast<uint64_t>(*latest_checkpoint_version));
  }
  out->set_architecture(models->config().ArchitectureKey());
  out->set_inference_precision(InferencePrecisionName(models->inference_precision()));
}

void CheckpointToProto(const storage::Checkpoint& stored, const std::string& architecture,
                       v1::Checkpoint* out) {
  out->set_version(static_cast<uint64_t>(stored.version));
  out->set_data(stored.blob);
  out->set_created_unix_ms(stored.created_unix_ms);
  out->set_architecture(architecture);
}

void CheckpointToProto(const RewardModels& models, std::string data, int64_t created_unix_ms,
                       v1::Checkpoint* out) {
  out->set_version(models.version());
  out->set_data(std::move(data));
  MetricsToProto(models.metrics(), out->mutable_metrics());
  out->set_architecture(models.config().ArchitectureKey());
  out->set_created_unix_ms(created_unix_ms);
}

}  // namespace ar3l::reward::server

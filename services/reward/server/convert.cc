#include "services/reward/server/convert.h"

#include <google/protobuf/descriptor.h>

#include <cctype>
#include <cmath>
#include <random>
#include <stdexcept>

#include "services/reward/engine/frame_intake.h"
#include "services/reward/engine/stored_frames.h"
#include "services/server_support/proto_image.h"

namespace ar3l::reward::server {

Status RequireSessionId(const std::string& id) {
  return id.empty() ? InvalidArgumentError("session_id: must not be empty") : Status::Ok();
}

Status CheckLabelerId(const std::string& labeler_id) {
  if (labeler_id.size() <= kMaxIdBytes) return Status::Ok();
  return InvalidArgumentError("labeler_id: " + std::to_string(labeler_id.size()) +
                              " bytes; at most " + std::to_string(kMaxIdBytes));
}

StatusOr<QueryStrategy> QueryStrategyFromProto(int value, const std::string& field) {
  switch (value) {
    case v1::QUERY_STRATEGY_UNSPECIFIED:
    case v1::QUERY_STRATEGY_UNIFORM: return QueryStrategy::kUniform;
    case v1::QUERY_STRATEGY_DISAGREEMENT: return QueryStrategy::kDisagreement;
    case v1::QUERY_STRATEGY_ENTROPY: return QueryStrategy::kEntropy;
    default:
      return InvalidArgumentError(field + ": " + std::to_string(value) +
                                  " is not QUERY_STRATEGY_UNIFORM (1), _DISAGREEMENT (2) or "
                                  "_ENTROPY (3)");
  }
}

v1::QueryStrategy QueryStrategyToProto(QueryStrategy strategy) {
  switch (strategy) {
    case QueryStrategy::kDisagreement: return v1::QUERY_STRATEGY_DISAGREEMENT;
    case QueryStrategy::kEntropy: return v1::QUERY_STRATEGY_ENTROPY;
    case QueryStrategy::kUniform: break;
  }
  return v1::QUERY_STRATEGY_UNIFORM;
}

StatusOr<SessionSettings> SettingsFromProto(const v1::SessionConfig& c,
                                            InferencePrecision default_precision) {
  SessionSettings s;
  s.goal = c.goal();
  if (c.has_alpha()) s.rule.alpha = c.alpha();
  if (c.has_tau()) s.rule.tau = c.tau();
  if (c.k() != 0) s.rule.k = c.k();
  switch (c.absolute_term()) {
    case v1::SessionConfig::ABSOLUTE_TERM_UNSPECIFIED:
    case v1::SessionConfig::ABSOLUTE_TERM_LEVEL: s.rule.absolute_term = AbsoluteTerm::kLevel; break;
    case v1::SessionConfig::ABSOLUTE_TERM_POTENTIAL:
      s.rule.absolute_term = AbsoluteTerm::kPotential;
      break;
    default:
      return InvalidArgumentError("config.absolute_term: " + std::to_string(c.absolute_term()) +
                                  " is not ABSOLUTE_TERM_LEVEL (1) or ABSOLUTE_TERM_POTENTIAL (2)");
  }
  if (c.has_potential_gamma()) s.rule.potential_gamma = c.potential_gamma();
  // Clamped like the sizes below: a value past int's range must not wrap to a negative one.
  if (c.ensemble_size() != 0)
    s.model.ensemble_size = static_cast<int>(std::min(c.ensemble_size(), 1u << 20));
  if (!c.backbone().empty()) {
    auto backbone = ParseBackbone(c.backbone());
    if (!backbone.ok())
      return InvalidArgumentError("config.backbone: " + backbone.status().message());
    s.model.backbone = *backbone;
  }
  if (c.input_width() != 0)
    s.model.input_width = static_cast<int>(std::min(c.input_width(), 1u << 20));
  if (c.input_height() != 0)
    s.model.input_height = static_cast<int>(std::min(c.input_height(), 1u << 20));
  if (c.embedding_dim() != 0)
    s.model.embedding_dim = static_cast<int>(std::min(c.embedding_dim(), 1u << 20));
  if (c.head_hidden() != 0)
    s.model.head_hidden = static_cast<int>(std::min(c.head_hidden(), 1u << 20));
  if (c.batch_size() != 0)
    s.model.batch_size = static_cast<int>(std::min(c.batch_size(), 1u << 20));
  if (c.learning_rate() != 0) s.model.learning_rate = c.learning_rate();
  // Unset: a random seed (reported back in the session's config), as the proto promises.
  s.model.seed = c.has_seed() ? c.seed() : std::random_device{}();
  if (c.has_pairs_per_1000_steps()) s.pairs_per_1000_steps = c.pairs_per_1000_steps();
  if (c.has_updates_per_1000_steps()) s.updates_per_1000_steps = c.updates_per_1000_steps();
  if (c.replay_episodes() != 0) s.replay_episodes = c.replay_episodes();
  if (c.replay_bytes() != 0) s.replay_bytes = c.replay_bytes();
  if (c.replay_keep_fraction() != 0) s.replay_keep_fraction = c.replay_keep_fraction();
  if (c.has_query_image_max_side()) s.query_image_max_side = c.query_image_max_side();
  switch (c.query_image_encoding()) {
    case v1::Image::ENCODING_UNSPECIFIED:
    case v1::Image::PNG: s.query_image_jpeg = false; break;
    case v1::Image::JPEG: s.query_image_jpeg = true; break;
    default: return InvalidArgumentError("config.query_image_encoding: must be PNG or JPEG");
  }
  if (c.query_image_jpeg_quality() != 0) s.query_image_jpeg_quality = c.query_image_jpeg_quality();
  if (c.checkpoint_every_versions() != 0)
    s.checkpoint_every_versions = c.checkpoint_every_versions();
  if (c.keep_checkpoints() != 0) s.keep_checkpoints = c.keep_checkpoints();
  s.frozen = c.frozen();
  AR3L_ASSIGN_OR_RETURN(s.query_strategy,
                        QueryStrategyFromProto(c.query_strategy(), "config.query_strategy"));
  if (c.query_candidates() != 0) s.query_candidates = c.query_candidates();
  if (c.has_query_uniform_share()) s.query_uniform_share = c.query_uniform_share();
  if (c.has_audit_fraction()) s.audit_fraction = c.audit_fraction();
  s.promotion_gate = c.promotion_gate();
  if (c.has_promotion_margin()) s.promotion_margin = c.promotion_margin();
  if (c.has_relative_equal_fraction())
    s.model.relative_equal_fraction = c.relative_equal_fraction();
  if (c.has_noise_filter_quantile()) s.model.noise_filter_quantile = c.noise_filter_quantile();
  // Clamped: a value past int's range must not wrap to a negative one (Validate names it).
  if (c.has_noise_filter_warmup_updates()) {
    s.model.noise_filter_warmup_updates =
        static_cast<int>(std::min<uint32_t>(c.noise_filter_warmup_updates(), 1u << 30));
  }
  s.model.inference_precision = default_precision;
  if (!c.inference_precision().empty()) {
    auto precision = ParseInferencePrecision(c.inference_precision());
    if (!precision.ok())
      return InvalidArgumentError("config.inference_precision: " + precision.status().message());
    s.model.inference_precision = *precision;
  }
  AR3L_RETURN_IF_ERROR(s.Validate());
  return s;
}

v1::SessionConfig SettingsToProto(const SessionSettings& s) {
  v1::SessionConfig c;
  c.set_goal(s.goal);
  c.set_alpha(s.rule.alpha);
  c.set_tau(s.rule.tau);
  c.set_k(s.rule.k);
  c.set_absolute_term(s.rule.absolute_term == AbsoluteTerm::kPotential
                          ? v1::SessionConfig::ABSOLUTE_TERM_POTENTIAL
                          : v1::SessionConfig::ABSOLUTE_TERM_LEVEL);
  c.set_potential_gamma(s.rule.potential_gamma);
  c.set_ensemble_size(static_cast<uint32_t>(s.model.ensemble_size));
  c.set_backbone(BackboneName(s.model.backbone));
  c.set_input_width(static_cast<uint32_t>(s.model.input_width));
  c.set_input_height(static_cast<uint32_t>(s.model.input_height));
  c.set_embedding_dim(static_cast<uint32_t>(s.model.embedding_dim));
  c.set_head_hidden(static_cast<uint32_t>(s.model.head_hidden));
  c.set_batch_size(static_cast<uint32_t>(s.model.batch_size));
  c.set_learning_rate(s.model.learning_rate);
  c.set_seed(s.model.seed);
  c.set_pairs_per_1000_steps(s.pairs_per_1000_steps);
  c.set_updates_per_1000_steps(s.updates_per_1000_steps);
  c.set_replay_episodes(s.replay_episodes);
  c.set_replay_bytes(s.replay_bytes);
  c.set_replay_keep_fraction(s.replay_keep_fraction);
  c.set_query_image_max_side(s.query_image_max_side);
  c.set_query_image_encoding(s.query_image_jpeg ? v1::Image::JPEG : v1::Image::PNG);
  c.set_query_image_jpeg_quality(s.query_image_jpeg_quality);
  c.set_checkpoint_every_versions(s.checkpoint_every_versions);
  c.set_keep_checkpoints(s.keep_checkpoints);
  c.set_frozen(s.frozen);
  c.set_query_strategy(QueryStrategyToProto(s.query_strategy));
  c.set_query_candidates(s.query_candidates);
  c.set_query_uniform_share(s.query_uniform_share);
  c.set_audit_fraction(s.audit_fraction);
  c.set_promotion_gate(s.promotion_gate);
  c.set_promotion_margin(s.promotion_margin);
  c.set_relative_equal_fraction(s.model.relative_equal_fraction);
  c.set_noise_filter_quantile(s.model.noise_filter_quantile);
  c.set_noise_filter_warmup_updates(static_cast<uint32_t>(s.model.noise_filter_warmup_updates));
  c.set_inference_precision(InferencePrecisionName(s.model.inference_precision));
  return c;
}

void RewardToProto(const RewardValues& r, v1::Reward* out) {
  out->set_absolute(r.absolute);
  out->set_relative(r.relative);
  out->set_dual(r.dual);
  out->set_model_version(r.model_version);
  out->set_absolute_std(r.absolute_std);
  out->set_relative_p_forward(r.relative_p_forward);
  out->set_relative_p_backward(r.relative_p_backward);
  out->set_relative_std_forward(r.relative_std_forward);
  out->set_relative_std_backward(r.relative_std_backward);
  out->set_absolute_term(r.absolute_term);
}

StatusOr<storage::Frame> FrameFromProto(const v1::Image& image, const std::string& where) {
  auto view = ViewOfProtoImage(image, where);
  if (!view.ok()) return view.status();
  storage::Frame frame;
  frame.encoding = ToStorage(view->encoding);
  frame.width = static_cast<int>(std::min(image.width(), 1u << 30));
  frame.height = static_cast<int>(std::min(image.height(), 1u << 30));
  frame.data = image.data();
  frame.env_id = "inline";
  return frame;
}

void FrameToProto(const storage::StoredFrame& stored, v1::Image* out) {
  const storage::Frame& f = stored.frame;
  out->set_encoding(f.encoding == storage::ImageEncoding::kRaw    ? v1::Image::RAW_RGB8
                    : f.encoding == storage::ImageEncoding::kJpeg ? v1::Image::JPEG
                                                                  : v1::Image::PNG);
  out->set_data(f.data);
  out->set_width(static_cast<uint32_t>(f.width));
  out->set_height(static_cast<uint32_t>(f.height));
}

void MetricsToProto(const TrainingMetrics& m, v1::TrainingMetrics* out) {
  out->set_updates(m.updates);
  out->set_labels_used(m.labels_used);
  out->set_absolute_loss(m.absolute_loss);
  out->set_absolute_accuracy(m.absolute_accuracy);
  out->set_relative_loss(m.relative_loss);
  out->set_relative_accuracy(m.relative_accuracy);
  out->set_audit_pairs(m.audit_pairs);
  out->set_audit_absolute_accuracy(m.audit_absolute_accuracy);
  out->set_audit_relative_accuracy(m.audit_relative_accuracy);
  out->set_noise_flagged_absolute(m.noise_flagged_absolute);
  out->set_noise_flagged_relative(m.noise_flagged_relative);
}

StatusOr<storage::LabelSubmission> SubmissionFromProto(const v1::LabelRecord& record) {
  if (!record.has_label()) return InvalidArgumentError("label: missing");
  storage::LabelRecord stored;
  stored.label = record.label();
  stored.source_backend = record.source_backend();
  stored.model = record.model();
  stored.prompt_style = record.prompt_style();
  stored.raw_answer = record.raw_answer();
  stored.latency_ms = record.latency_ms();
  stored.input_tokens = record.input_tokens();
  stored.output_tokens = record.output_tokens();
  switch (record.target_case()) {
    case v1::LabelRecord::kQueryId:
      return storage::LabelSubmission(storage::QueryLabel{record.query_id(), stored});
    case v1::LabelRecord::kInlinePair: {
      const v1::InlinePair& pair = record.inline_pair();
      AR3L_ASSIGN_OR_RETURN(storage::Frame first,
                            FrameFromProto(pair.first(), "inline_pair.first"));
      AR3L_ASSIGN_OR_RETURN(storage::Frame second,
                            FrameFromProto(pair.second(), "inline_pair.second"));
      if (pair.has_ground_truth_first()) first.ground_truth = pair.ground_truth_first();
      if (pair.has_ground_truth_second()) second.ground_truth = pair.ground_truth_second();
      second.step = 1;
      return storage::LabelSubmission(
          storage::InlineLabel{pair.session_id(), std::move(first), std::move(second), stored});
    }
    default: return InvalidArgumentError("set query_id or inline_pair");
  }
}

StatusOr<storage::LabelSubmission> SubmissionFromProto(const v1::LabelRecord& record,
                                                       const std::string& where) {
  StatusOr<storage::LabelSubmission> submission = SubmissionFromProto(record);
  if (submission.ok()) return submission;
  return Status(submission.status().code(), ItemReason(where, submission.status().message()));
}

v1::IngestLabelsResponse::Item::Outcome OutcomeToProto(storage::LabelOutcome::Kind kind) {
  switch (kind) {
    case storage::LabelOutcome::Kind::kAccepted: return v1::IngestLabelsResponse::Item::ACCEPTED;
    case storage::LabelOutcome::Kind::kDuplicate: return v1::IngestLabelsResponse::Item::DUPLICATE;
    case storage::LabelOutcome::Kind::kRejected: break;
  }
  return v1::IngestLabelsResponse::Item::REJECTED;
}

std::string ItemReason(const std::string& where, const std::string& reason) {
  size_t end = 0;
  while (end < reason.size() && (std::islower(static_cast<unsigned char>(reason[end])) ||
                                 reason[end] == '_' || reason[end] == '.')) {
    ++end;
  }
  const bool field_path = end > 0 && reason.compare(end, 2, ": ") == 0;
  return where + (field_path ? "." : ": ") + reason;
}

ObservationViews ViewObservations(
    const google::protobuf::RepeatedPtrField<v1::Observation>& observations) {
  ObservationViews out;
  out.invalid.assign(observations.size(), std::nullopt);
  out.usable.reserve(observations.size());
  for (int i = 0; i < observations.size(); ++i) {
    const v1::Observation& obs = observations.Get(i);
    if (obs.has_ground_truth() && !std::isfinite(obs.ground_truth())) {
      out.invalid[i] = InvalidArgumentError("ground_truth: must be finite");
      continue;
    }
    if (obs.has_env_reward() && !std::isfinite(obs.env_reward())) {
      out.invalid[i] = InvalidArgumentError("env_reward: must be finite");
      continue;
    }
    auto view = ViewOfProtoImage(obs.frame(), "frame");
    if (!view.ok()) {
      out.invalid[i] = view.status();
      continue;
    }
    out.usable.push_back(
        {obs.env_id(), obs.episode_id(), obs.step(), *view,
         obs.has_ground_truth() ? std::optional<double>(obs.ground_truth()) : std::nullopt,
         obs.has_env_reward() ? std::optional<double>(obs.env_reward()) : std::nullopt});
    out.position.push_back(i);
  }
  return out;
}

uint64_t ItemsToProto(const ObservationViews& views,
                      const std::vector<StatusOr<RewardValues>>& results,
                      google::protobuf::RepeatedPtrField<v1::ComputeRewardsResponse::Item>* items) {
  const size_t count = views.invalid.size();
  std::vector<const StatusOr<RewardValues>*> by_item(count, nullptr);
  for (size_t j = 0; j < results.size(); ++j) by_item[views.position[j]] = &results[j];
  uint64_t ok = 0;
  items->Reserve(static_cast<int>(count));
  for (size_t i = 0; i < count; ++i) {
    v1::ComputeRewardsResponse::Item* item = items->Add();
    const std::optional<Status>& invalid = views.invalid[i];
    const Status status = invalid ? *invalid : by_item[i]->status();
    if (!status.ok()) {
      // Both name the field within the observation ("frame: ..."); the item's place names it.
      item->mutable_error()->set_code(static_cast<int32_t>(status.code()));
      item->mutable_error()->set_message("observations[" + std::to_string(i) + "]." +
                                         status.message());
      continue;
    }
    RewardToProto(by_item[i]->value(), item->mutable_reward());
    ++ok;
  }
  return ok;
}

void QueryToProto(const storage::LeasedQuery& leased, v1::Query* out) {
  out->set_id(leased.query.id);
  out->set_session_id(leased.query.session_id);
  out->set_goal(leased.goal);
  FrameToProto(leased.first, out->mutable_first());
  FrameToProto(leased.second, out->mutable_second());
  if (leased.first.frame.ground_truth)
    out->set_ground_truth_first(*leased.first.frame.ground_truth);
  if (leased.second.frame.ground_truth)
    out->set_ground_truth_second(*leased.second.frame.ground_truth);
  if (leased.query.lease_deadline_unix_ms) {
    out->set_lease_deadline_unix_ms(*leased.query.lease_deadline_unix_ms);
  }
  out->set_attempts(static_cast<uint32_t>(leased.query.attempts));
  out->set_status(v1::Query::LEASED);
  const std::string& strategy = leased.query.selection.strategy;
  if (strategy == "disagreement") {
    out->set_selected_by(v1::QUERY_STRATEGY_DISAGREEMENT);
  } else if (strategy == "entropy") {
    out->set_selected_by(v1::QUERY_STRATEGY_ENTROPY);
  } else if (strategy == "uniform") {
    out->set_selected_by(v1::QUERY_STRATEGY_UNIFORM);
  }  // "": stored before the column existed, UNSPECIFIED
  if (leased.query.selection.score) out->set_selection_score(*leased.query.selection.score);
}

v1::Query::Status QueryStatusToProto(storage::QueryStatus status) {
  switch (status) {
    case storage::QueryStatus::kPending: return v1::Query::PENDING;
    case storage::QueryStatus::kLeased: return v1::Query::LEASED;
    case storage::QueryStatus::kLabelled: return v1::Query::LABELLED;
    case storage::QueryStatus::kFailed: return v1::Query::FAILED;
  }
  return v1::Query::STATUS_UNSPECIFIED;
}

v1::Counters CountersToProto(const SessionCounters& c,
                             const std::optional<storage::QueryStatusCounts>& queries) {
  v1::Counters out;
  out.set_frames(c.frames);
  out.set_frame_errors(c.frame_errors);
  out.set_env_steps(c.frames);  // each rewarded observation is one env step
  out.set_queries_sampled(c.queries_sampled);
  out.set_train_updates(c.train_updates);
  out.set_train_updates_dropped(c.train_updates_dropped);
  out.set_env_reward_sum(c.env_reward_sum);
  out.set_env_reward_frames(c.env_reward_frames);
  out.set_labels(c.labels_stored);
  out.set_labels_duplicate(c.labels_duplicate);
  out.set_labels_rejected(c.labels_rejected);
  out.set_relabel_calls(c.relabel_calls);
  out.set_relabel_frames(c.relabel_frames);
  out.set_relabel_frame_errors(c.relabel_frame_errors);
  out.set_queries_sampled_active(c.queries_sampled_active);
  out.set_query_candidates_scored(c.query_candidates_scored);
  out.set_query_scoring_seconds(c.query_scoring_seconds);
  out.set_labels_audit(c.labels_audit);
  out.set_labels_with_ground_truth(c.labels_with_ground_truth);
  out.set_labels_agreeing_ground_truth(c.labels_agreeing_ground_truth);
  out.set_snapshots_promoted(c.snapshots_promoted);
  out.set_snapshots_refused(c.snapshots_refused);
  out.set_labels_human(c.labels_human);
  out.set_labels_overruled(c.labels_overruled);
  if (queries) {
    out.set_queries_pending(queries->pending);
    out.set_queries_leased(queries->leased);
    out.set_queries_labelled(queries->labelled);
    out.set_queries_failed(queries->failed);
  }
  return out;
}

void AddCounters(const v1::Counters& from, v1::Counters* to) {
  using google::protobuf::FieldDescriptor;
  const google::protobuf::Descriptor* descriptor = v1::Counters::descriptor();
  const google::protobuf::Reflection* reflection = v1::Counters::GetReflection();
  for (int i = 0; i < descriptor->field_count(); ++i) {
    const FieldDescriptor* field = descriptor->field(i);
    switch (field->cpp_type()) {
      case FieldDescriptor::CPPTYPE_UINT64:
        reflection->SetUInt64(
            to, field, reflection->GetUInt64(*to, field) + reflection->GetUInt64(from, field));
        break;
      case FieldDescriptor::CPPTYPE_DOUBLE:
        reflection->SetDouble(
            to, field, reflection->GetDouble(*to, field) + reflection->GetDouble(from, field));
        break;
      default:
        throw std::logic_error("ar3l.v1.Counters." + std::string(field->name()) +
                               ": AddCounters sums uint64 and double fields only");
    }
  }
}

void AddReplay(const SessionCounters& c, const SessionSettings& settings, v1::ReplayUsage* replay) {
  replay->set_episodes(replay->episodes() + c.replay_episodes);
  replay->set_frames(replay->frames() + c.replay_frames);
  replay->set_bytes(replay->bytes() + c.replay_bytes);
  replay->set_capacity_episodes(replay->capacity_episodes() + settings.replay_episodes);
  replay->set_capacity_bytes(replay->capacity_bytes() + settings.replay_bytes);
}

}  // namespace ar3l::reward::server

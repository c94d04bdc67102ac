#include "services/reward/engine/session_settings.h"

#include <cmath>
#include <map>
#include <sstream>

#include "services/reward/config_text.h"

namespace ar3l::reward {
namespace {

std::string Number(double value) {
  std::ostringstream out;
  out.precision(17);
  out << value;
  return out.str();
}

// For messages: the value as a person wrote it (tau travels as a float: 0.3 stays "0.3").
std::string Shown(double value) {
  std::ostringstream out;
  out.precision(7);
  out << value;
  return out.str();
}

// Reads `value` into `*field` in the field's own type (see config_text.h).
template <typename T>
Status ParseField(const std::string& key, const std::string& value, T* field) {
  auto parsed = ParseConfigNumber<T>("session settings", key, value);
  if (!parsed.ok()) return parsed.status();
  *field = *parsed;
  return Status::Ok();
}

// Flags are written as 0 or 1.
Status ParseFlag(const std::string& key, const std::string& value, bool* flag) {
  if (value != "0" && value != "1") {
    return InvalidArgumentError("session settings: " + key + "='" + value + "' is not 0 or 1");
  }
  *flag = value == "1";
  return Status::Ok();
}

Status ParseQueryStrategy(const std::string& value, QueryStrategy* strategy) {
  for (QueryStrategy s :
       {QueryStrategy::kUniform, QueryStrategy::kDisagreement, QueryStrategy::kEntropy}) {
    if (value == QueryStrategyName(s)) {
      *strategy = s;
      return Status::Ok();
    }
  }
  return InvalidArgumentError("session settings: query_strategy='" + value +
                              "' is not uniform, disagreement or entropy");
}

}  // namespace

const char* QueryStrategyName(QueryStrategy strategy) {
  switch (strategy) {
    case QueryStrategy::kDisagreement: return "disagreement";
    case QueryStrategy::kEntropy: return "entropy";
    case QueryStrategy::kUniform: break;
  }
  return "uniform";
}

Status SessionSettings::Validate() const {
  if (goal.empty()) return InvalidArgumentError("config.goal: must not be empty");
  if (goal.size() > 4096) return InvalidArgumentError("config.goal: longer than 4096 bytes");
  if (goal.find('\n') != std::string::npos) {
    return InvalidArgumentError("config.goal: must be one line");
  }
  if (!(rule.alpha >= 0.0f && rule.alpha <= 1.0f)) {
    return InvalidArgumentError("config.alpha: " + Shown(rule.alpha) + " is outside [0, 1]");
  }
  if (!(rule.tau >= 0.5f && rule.tau < 1.0f)) {
    return InvalidArgumentError("config.tau: " + Shown(rule.tau) + " is outside [0.5, 1)");
  }
  if (!(rule.potential_gamma >= 0.0f && rule.potential_gamma <= 1.0f)) {
    return InvalidArgumentError("config.potential_gamma: " + Shown(rule.potential_gamma) +
                                " is outside [0, 1]");
  }
  if (rule.k < 1 || rule.k > 10000) {
    return InvalidArgumentError("config.k: " + std::to_string(rule.k) + " is outside 1..10000");
  }
  if (pairs_per_1000_steps > 1000) {
    return InvalidArgumentError("config.pairs_per_1000_steps: " +
                                std::to_string(pairs_per_1000_steps) + " is outside 0..1000");
  }
  if (updates_per_1000_steps > 10000) {
    return InvalidArgumentError("config.updates_per_1000_steps: " +
                                std::to_string(updates_per_1000_steps) + " is outside 0..10000");
  }
  if (replay_episodes < 1) {
    return InvalidArgumentError("config.replay_episodes: must be at least 1");
  }
  if (replay_bytes < (1u << 20)) {
    return InvalidArgumentError("config.replay_bytes: " + std::to_string(replay_bytes) +
                                " is below 1048576 (1 MiB)");
  }
  if (!(replay_keep_fraction > 0.0 && replay_keep_fraction <= 1.0)) {
    return InvalidArgumentError("config.replay_keep_fraction: must be in (0, 1]");
  }
  if (query_image_max_side != 0 && (query_image_max_side < 16 || query_image_max_side > 16384)) {
    return InvalidArgumentError("config.query_image_max_side: " +
                                std::to_string(query_image_max_side) + " is not 0 or 16..16384");
  }
  if (query_image_jpeg_quality < 1 || query_image_jpeg_quality > 100) {
    return InvalidArgumentError("config.query_image_jpeg_quality: must be in 1..100");
  }
  if (keep_checkpoints < 1 || keep_checkpoints > 1000) {
    return InvalidArgumentError("config.keep_checkpoints: must be in 1..1000");
  }
  if (checkpoint_every_versions < 1) {
    return InvalidArgumentError("config.checkpoint_every_versions: must be >= 1");
  }
  if (query_candidates < 1 || query_candidates > 100) {
    return InvalidArgumentError("config.query_candidates: " + std::to_string(query_candidates) +
                                " is outside 1..100");
  }
  if (!(query_uniform_share >= 0.0 && query_uniform_share <= 1.0)) {
    return InvalidArgumentError("config.query_uniform_share: " + Shown(query_uniform_share) +
                                " is outside [0, 1]");
  }
  if (!(audit_fraction >= 0.0 && audit_fraction <= 0.5)) {
    return InvalidArgumentError("config.audit_fraction: " + Shown(audit_fraction) +
                                " is outside [0, 0.5]");
  }
  if (!(promotion_margin >= 0.0 && promotion_margin <= 1.0)) {
    return InvalidArgumentError("config.promotion_margin: " + Shown(promotion_margin) +
                                " is outside [0, 1]");
  }
  if (promotion_gate && audit_fraction == 0.0) {
    return InvalidArgumentError("config.promotion_gate: needs an audit set (audit_fraction is 0)");
  }
  Status model_status = model.Validate();
  // ModelConfig's messages start with the field's name.
  if (!model_status.ok()) return InvalidArgumentError("config." + model_status.message());
  return Status::Ok();
}

std::string SessionSettings::ToText() const {
  std::ostringstream out;
  out << "goal=" << goal << '\n'  // one line: Validate and FromText reject newlines in goals
      << "alpha=" << Number(rule.alpha) << '\n'
      << "tau=" << Number(rule.tau) << '\n'
      << "k=" << rule.k << '\n'
      << "absolute_term=" << (rule.absolute_term == AbsoluteTerm::kPotential ? 1 : 0) << '\n'
      << "potential_gamma=" << Number(rule.potential_gamma) << '\n'
      << "model=" << model.ToText() << '\n'
      << "pairs_per_1000_steps=" << pairs_per_1000_steps << '\n'
      << "updates_per_1000_steps=" << updates_per_1000_steps << '\n'
      << "replay_episodes=" << replay_episodes << '\n'
      << "replay_bytes=" << replay_bytes << '\n'
      << "replay_keep_fraction=" << Number(replay_keep_fraction) << '\n'
      << "query_image_max_side=" << query_image_max_side << '\n'
      << "query_image_jpeg=" << (query_image_jpeg ? 1 : 0) << '\n'
      << "query_image_jpeg_quality=" << query_image_jpeg_quality << '\n'
      << "checkpoint_every_versions=" << checkpoint_every_versions << '\n'
      << "keep_checkpoints=" << keep_checkpoints << '\n'
      << "frozen=" << (frozen ? 1 : 0) << '\n'
      << "query_strategy=" << QueryStrategyName(query_strategy) << '\n'
      << "query_candidates=" << query_candidates << '\n'
      << "query_uniform_share=" << Number(query_uniform_share) << '\n'
      << "audit_fraction=" << Number(audit_fraction) << '\n'
      << "promotion_gate=" << (promotion_gate ? 1 : 0) << '\n'
      << "promotion_margin=" << Number(promotion_margin) << '\n';
  return out.str();
}

StatusOr<SessionSettings> SessionSettings::FromText(const std::string& text) {
  SessionSettings s;
  s.audit_fraction = 0;  // absent in settings stored before the audit set: none
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    const size_t eq = line.find('=');
    if (eq == std::string::npos)
      return InvalidArgumentError("session settings: bad line '" + line + "'");
    const std::string key = line.substr(0, eq), value = line.substr(eq + 1);
    if (key == "goal") {
      s.goal = value;
      continue;
    }
    if (key == "model") {
      auto model = ModelConfig::FromText(value);
      if (!model.ok()) return model.status();
      s.model = *model;
      continue;
    }
    Status parsed;
    if (key == "alpha") {
      parsed = ParseField(key, value, &s.rule.alpha);
    } else if (key == "tau") {
      parsed = ParseField(key, value, &s.rule.tau);
    } else if (key == "k") {
      parsed = ParseField(key, value, &s.rule.k);
    } else if (key == "absolute_term") {  // absent in settings stored before it existed: level
      bool potential = false;
      parsed = ParseFlag(key, value, &potential);
      s.rule.absolute_term = potential ? AbsoluteTerm::kPotential : AbsoluteTerm::kLevel;
    } else if (key == "potential_gamma") {
      parsed = ParseField(key, value, &s.rule.potential_gamma);
    } else if (key == "pairs_per_1000_steps") {
      parsed = ParseField(key, value, &s.pairs_per_1000_steps);
    } else if (key == "updates_per_1000_steps") {
      parsed = ParseField(key, value, &s.updates_per_1000_steps);
    } else if (key == "replay_episodes") {
      parsed = ParseField(key, value, &s.replay_episodes);
    } else if (key == "replay_bytes") {  // uint64, as in the proto: a double would round it
      parsed = ParseField(key, value, &s.replay_bytes);
    } else if (key == "replay_keep_fraction") {
      parsed = ParseField(key, value, &s.replay_keep_fraction);
    } else if (key == "query_image_max_side") {
      parsed = ParseField(key, value, &s.query_image_max_side);
    } else if (key == "checkpoint_every_versions") {
      parsed = ParseField(key, value, &s.checkpoint_every_versions);
    } else if (key == "frozen") {
      parsed = ParseFlag(key, value, &s.frozen);
    } else if (key == "query_image_jpeg") {
      parsed = ParseFlag(key, value, &s.query_image_jpeg);
    } else if (key == "query_image_jpeg_quality") {
      parsed = ParseField(key, value, &s.query_image_jpeg_quality);
    } else if (key == "keep_checkpoints") {
      parsed = ParseField(key, value, &s.keep_checkpoints);
    } else if (key == "query_strategy") {
      parsed = ParseQueryStrategy(value, &s.query_strategy);
    } else if (key == "query_candidates") {
      parsed = ParseField(key, value, &s.query_candidates);
    } else if (key == "query_uniform_share") {
      parsed = ParseField(key, value, &s.query_uniform_share);
    } else if (key == "audit_fraction") {
      parsed = ParseField(key, value, &s.audit_fraction);
    } else if (key == "promotion_gate") {
      parsed = ParseFlag(key, value, &s.promotion_gate);
    } else if (key == "promotion_margin") {
      parsed = ParseField(key, value, &s.promotion_margin);
    } else {
      return InvalidArgumentError("session settings: unknown key '" + key + "'");
    }
    AR3L_RETURN_IF_ERROR(parsed);
  }
  AR3L_RETURN_IF_ERROR(s.Validate());
  return s;
}

}  // namespace ar3l::reward

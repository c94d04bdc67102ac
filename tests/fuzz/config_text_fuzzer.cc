// The stored config texts (services/reward/model_config.cc, engine/session_settings.cc and
// config_text.h): ModelConfig::FromText and SessionSettings::FromText on any text, and
// ToText -> FromText on any config that validates. A config that reads back differently, or
// not at all, breaks its session on the next restart (a seed of 2^63 made the server exit 1).
//
// Input: a first byte picking the mode, then
//   'M' <text>   ModelConfig::FromText         'S' <text>   SessionSettings::FromText
//   'm' <bytes>  a ModelConfig made of them    's' <bytes>  a SessionSettings made of them
#include <fuzzer/FuzzedDataProvider.h>

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <functional>
#include <limits>
#include <map>
#include <optional>
#include <sstream>

#include "services/reward/engine/session_settings.h"
#include "services/reward/model_config.h"
#include "tests/fuzz/fuzz_support.h"

using namespace ar3l;
using namespace ar3l::reward;

namespace {

// The decimal integer a strictly parsed value stands for ("007" is 7, "-0" is 0).
std::string Normalized(const std::string& value) {
  const bool negative = !value.empty() && value[0] == '-';
  std::string digits = value.substr(negative ? 1 : 0);
  const size_t first = digits.find_first_not_of('0');
  digits = first == std::string::npos ? "0" : digits.substr(first);
  return negative && digits != "0" ? "-" + digits : digits;
}

template <typename T>
std::function<void(const std::string&)> Integer(const T& field) {
  return [&field](const std::string& value) {
    FUZZ_CHECK(Normalized(value) == std::to_string(field));
  };
}
template <typename T>
std::function<void(const std::string&)> Real(const T& field) {
  return [&field](const std::string& value) {
    const T parsed = std::is_same_v<T, float> ? std::strtof(value.c_str(), nullptr)
                                              : std::strtod(value.c_str(), nullptr);
    FUZZ_CHECK(parsed == field);
  };
}

// Each key's value in `text` (the last one wins, as in FromText) read back from the parsed
// config: the text said exactly what the config holds, nothing wrapped or rounded.
void CheckFields(const std::string& text, char separator,
                 const std::map<std::string, std::function<void(const std::string&)>>& fields) {
  std::map<std::string, std::string> last;
  std::istringstream in(text);
  std::string item;
  while (std::getline(in, item, separator)) {
    const size_t eq = item.find('=');
    if (eq != std::string::npos) last[item.substr(0, eq)] = item.substr(eq + 1);
  }
  for (const auto& [key, value] : last) {
    auto check = fields.find(key);
    if (check != fields.end()) check->second(value);
  }
}

void CheckModelFields(const std::string& text, const ModelConfig& c) {
  CheckFields(text, ';',
              {{"input_width", Integer(c.input_width)},
               {"input_height", Integer(c.input_height)},
               {"ensemble_size", Integer(c.ensemble_size)},
               {"embedding_dim", Integer(c.embedding_dim)},
               {"head_hidden", Integer(c.head_hidden)},
               {"batch_size", Integer(c.batch_size)},
               {"seed", Integer(c.seed)},
               {"learning_rate", Real(c.learning_rate)}});
}

void CheckSessionFields(const std::string& text, const SessionSettings& s) {
  CheckFields(text, '\n',
              {{"alpha", Real(s.rule.alpha)},
               {"tau", Real(s.rule.tau)},
               {"k", Integer(s.rule.k)},
               {"potential_gamma", Real(s.rule.potential_gamma)},
               {"pairs_per_1000_steps", Integer(s.pairs_per_1000_steps)},
               {"updates_per_1000_steps", Integer(s.updates_per_1000_steps)},
               {"replay_episodes", Integer(s.replay_episodes)},
               {"replay_bytes", Integer(s.replay_bytes)},
               {"replay_keep_fraction", Real(s.replay_keep_fraction)},
               {"query_image_max_side", Integer(s.query_image_max_side)},
               {"query_image_jpeg_quality", Integer(s.query_image_jpeg_quality)},
               {"checkpoint_every_versions", Integer(s.checkpoint_every_versions)},
               {"keep_checkpoints", Integer(s.keep_checkpoints)},
               {"model", [&s](const std::string& value) { CheckModelFields(value, s.model); }}});
}

// A lenient reader of the same texts (strtoll and friends, the field's range checked), for the
// converse: a text that is exactly what ToText writes for a valid config must read back.
template <typename T>
bool Lenient(const std::string& value, T* field) {
  if (value.empty()) return false;
  char* end = nullptr;
  errno = 0;
  if constexpr (std::is_same_v<T, float>) {
    *field = std::strtof(value.c_str(), &end);
  } else if constexpr (std::is_same_v<T, double>) {
    *field = std::strtod(value.c_str(), &end);
  } else if constexpr (std::is_signed_v<T>) {
    const long long v = std::strtoll(value.c_str(), &end, 10);
    if (v < std::numeric_limits<T>::min() || v > std::numeric_limits<T>::max()) return false;
    *field = static_cast<T>(v);
  } else {
    if (value[0] == '-') return false;
    const unsigned long long v = std::strtoull(value.c_str(), &end, 10);
    if (v > std::numeric_limits<T>::max()) return false;
    *field = static_cast<T>(v);
  }
  return errno == 0 && end == value.c_str() + value.size();
}

std::optional<ModelConfig> LenientModel(const std::string& text) {
  ModelConfig c;
  std::istringstream in(text);
  std::string item;
  while (std::getline(in, item, ';')) {
    const size_t eq = item.find('=');
    if (eq == std::string::npos) return std::nullopt;
    const std::string key = item.substr(0, eq), value = item.substr(eq + 1);
    bool ok = true;
    if (key == "backbone") {
      if (value != "cnn" && value != "resnet18") return std::nullopt;
      c.backbone = value == "cnn" ? Backbone::kCnn : Backbone::kResNet18;
    } else if (key == "input_width")
      ok = Lenient(value, &c.input_width);
    else if (key == "input_height")
      ok = Lenient(value, &c.input_height);
    else if (key == "ensemble_size")
      ok = Lenient(value, &c.ensemble_size);
    else if (key == "embedding_dim")
      ok = Lenient(value, &c.embedding_dim);
    else if (key == "head_hidden")
      ok = Lenient(value, &c.head_hidden);
    else if (key == "batch_size")
      ok = Lenient(value, &c.batch_size);
    else if (key == "seed")
      ok = Lenient(value, &c.seed);
    else if (key == "learning_rate")
      ok = Lenient(value, &c.learning_rate);
    else
      return std::nullopt;
    if (!ok) return std::nullopt;
  }
  return c;
}

std::optional<SessionSettings> LenientSession(const std::string& text) {
  SessionSettings s;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    const size_t eq = line.find('=');
    if (eq == std::string::npos) return std::nullopt;
    const std::string key = line.substr(0, eq), value = line.substr(eq + 1);
    bool ok = true;
    bool flag = false;
    if (key == "goal")
      s.goal = value;
    else if (key == "model") {
      auto model = LenientModel(value);
      if (!model) return std::nullopt;
      s.model = *model;
    } else if (key == "alpha")
      ok = Lenient(value, &s.rule.alpha);
    else if (key == "tau")
      ok = Lenient(value, &s.rule.tau);
    else if (key == "k")
      ok = Lenient(value, &s.rule.k);
    else if (key == "potential_gamma")
      ok = Lenient(value, &s.rule.potential_gamma);
    else if (key == "pairs_per_1000_steps")
      ok = Lenient(value, &s.pairs_per_1000_steps);
    else if (key == "updates_per_1000_steps")
      ok = Lenient(value, &s.updates_per_1000_steps);
    else if (key == "replay_episodes")
      ok = Lenient(value, &s.replay_episodes);
    else if (key == "replay_bytes")
      ok = Lenient(value, &s.replay_bytes);
    else if (key == "replay_keep_fraction")
      ok = Lenient(value, &s.replay_keep_fraction);
    else if (key == "query_image_max_side")
      ok = Lenient(value, &s.query_image_max_side);
    else if (key == "query_image_jpeg_quality")
      ok = Lenient(value, &s.query_image_jpeg_quality);
    else if (key == "checkpoint_every_versions")
      ok = Lenient(value, &s.checkpoint_every_versions);
    else if (key == "keep_checkpoints")
      ok = Lenient(value, &s.keep_checkpoints);
    else if (key == "absolute_term" || key == "query_image_jpeg" || key == "frozen") {
      if (value != "0" && value != "1") return std::nullopt;
      flag = value == "1";
      if (key == "absolute_term")
        s.rule.absolute_term = flag ? AbsoluteTerm::kPotential : AbsoluteTerm::kLevel;
      if (key == "query_image_jpeg") s.query_image_jpeg = flag;
      if (key == "frozen") s.frozen = flag;
    } else
      return std::nullopt;
    if (!ok) return std::nullopt;
  }
  return s;
}

// What ToText writes reads back, exactly.
void CheckModelRoundTrip(const ModelConfig& config) {
  // Only validated configs are stored (an invalid one's text may read as another config).
  if (!config.Validate().ok()) return;
  const std::string text = config.ToText();
  const StatusOr<ModelConfig> again = ModelConfig::FromText(text);
  FUZZ_CHECK(again.ok());
  FUZZ_CHECK(again->ToText() == text);
  FUZZ_CHECK(again->seed == config.seed && again->learning_rate == config.learning_rate);
  FUZZ_CHECK(again->ArchitectureMismatch(config).empty());
}

void CheckSessionRoundTrip(const SessionSettings& settings) {
  if (!settings.Validate().ok()) return;  // e.g. a goal with a newline reads as other lines
  const std::string text = settings.ToText();
  const StatusOr<SessionSettings> again = SessionSettings::FromText(text);
  FUZZ_CHECK(again.ok());
  FUZZ_CHECK(again->ToText() == text);
  FUZZ_CHECK(again->goal == settings.goal && again->model.seed == settings.model.seed &&
             again->replay_bytes == settings.replay_bytes);
}

// Mostly in range (so that a good share of configs validate), sometimes anything.
template <typename T>
T Pick(FuzzedDataProvider& in, T low, T high) {
  return in.ConsumeBool() ? in.ConsumeIntegralInRange<T>(low, high) : in.ConsumeIntegral<T>();
}
template <typename T>
T PickReal(FuzzedDataProvider& in, T low, T high) {
  switch (in.ConsumeIntegralInRange(0, 3)) {
    case 0: return low + (high - low) * static_cast<T>(in.ConsumeProbability<double>());
    case 1: return in.ConsumeFloatingPoint<T>();
    case 2:
      return in.PickValueInArray<T>({T(0), T(1), -T(0), std::numeric_limits<T>::infinity(),
                                     std::numeric_limits<T>::quiet_NaN(),
                                     std::numeric_limits<T>::denorm_min(),
                                     std::numeric_limits<T>::max(), T(0.5), T(0.52)});
    default: return static_cast<T>(in.ConsumeFloatingPointInRange<double>(low, high));
  }
}

ModelConfig MakeModel(FuzzedDataProvider& in) {
  ModelConfig c;
  c.backbone = in.ConsumeBool() ? Backbone::kCnn : Backbone::kResNet18;
  c.input_width = Pick(in, 1, 1100);
  c.input_height = Pick(in, 1, 1100);
  c.ensemble_size = Pick(in, 1, 33);
  c.embedding_dim = Pick(in, 1, 4097);
  c.head_hidden = Pick(in, 1, 4097);
  c.learning_rate = PickReal(in, 0.0, 1.0);
  c.batch_size = Pick(in, 1, 4097);
  c.seed = in.ConsumeBool() ? in.PickValueInArray<uint64_t>(
                                  {0, 1, uint64_t{1} << 63, (uint64_t{1} << 63) - 1,
                                   (uint64_t{1} << 63) + 1, std::numeric_limits<uint64_t>::max()})
                            : in.ConsumeIntegral<uint64_t>();
  return c;
}

SessionSettings MakeSession(FuzzedDataProvider& in) {
  SessionSettings s;
  s.model = MakeModel(in);
  s.goal = in.ConsumeRandomLengthString(64);
  s.rule.alpha = PickReal(in, 0.0f, 1.0f);
  s.rule.tau = PickReal(in, 0.5f, 1.0f);
  s.rule.k = Pick<uint32_t>(in, 1, 10001);
  s.rule.absolute_term = in.ConsumeBool() ? AbsoluteTerm::kPotential : AbsoluteTerm::kLevel;
  s.rule.potential_gamma = PickReal(in, 0.0f, 1.0f);
  s.pairs_per_1000_steps = Pick<uint32_t>(in, 0, 1001);
  s.updates_per_1000_steps = Pick<uint32_t>(in, 0, 10001);
  s.replay_episodes = Pick<uint32_t>(in, 0, 100000);
  s.replay_bytes = Pick<uint64_t>(in, 1u << 20, uint64_t{1} << 40);
  s.replay_keep_fraction = PickReal(in, 0.0, 1.0);
  s.query_image_max_side = Pick<uint32_t>(in, 0, 16385);
  s.query_image_jpeg = in.ConsumeBool();
  s.query_image_jpeg_quality = Pick<uint32_t>(in, 1, 101);
  s.checkpoint_every_versions = Pick<uint32_t>(in, 0, 1000);
  s.keep_checkpoints = Pick<uint32_t>(in, 0, 1001);
  s.frozen = in.ConsumeBool();
  return s;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return -1;
  const std::string text(fuzz::AsText(data + 1, size - 1));
  FuzzedDataProvider in(data + 1, size - 1);
  switch (data[0]) {
    case 'M': {
      const StatusOr<ModelConfig> config = ModelConfig::FromText(text);
      if (const auto lenient = LenientModel(text);
          lenient && lenient->ToText() == text && lenient->Validate().ok()) {
        FUZZ_CHECK(config.ok());  // ToText's own output of a valid config
      }
      if (!config.ok()) {
        FUZZ_CHECK(config.status().code() == StatusCode::kInvalidArgument);
        break;
      }
      FUZZ_CHECK(config->Validate().ok());
      CheckModelFields(text, *config);
      CheckModelRoundTrip(*config);
      break;
    }
    case 'S': {
      const StatusOr<SessionSettings> settings = SessionSettings::FromText(text);
      if (const auto lenient = LenientSession(text);
          lenient && lenient->ToText() == text && lenient->Validate().ok()) {
        FUZZ_CHECK(settings.ok());  // ToText's own output of a valid config
      }
      if (!settings.ok()) {
        FUZZ_CHECK(settings.status().code() == StatusCode::kInvalidArgument);
        break;
      }
      FUZZ_CHECK(settings->Validate().ok());
      CheckSessionFields(text, *settings);
      CheckSessionRoundTrip(*settings);
      break;
    }
    case 'm': CheckModelRoundTrip(MakeModel(in)); break;
    case 's': CheckSessionRoundTrip(MakeSession(in)); break;
    default: return -1;
  }
  return 0;
}

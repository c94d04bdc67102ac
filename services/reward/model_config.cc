#include "services/reward/model_config.h"

#include <map>
#include <sstream>
#include <utility>

#include "services/reward/config_text.h"

namespace ar3l::reward {
namespace {

constexpr int kMaxInputSide = 1024;
constexpr int kMaxEnsemble = 32;

using FieldMap = std::map<std::string, std::string>;

FieldMap ArchitectureFields(const ModelConfig& c) {
  return {{"backbone", BackboneName(c.backbone)},
          {"input_width", std::to_string(c.input_width)},
          {"input_height", std::to_string(c.input_height)},
          {"ensemble_size", std::to_string(c.ensemble_size)},
          {"embedding_dim", std::to_string(c.embedding_dim)},
          {"head_hidden", std::to_string(c.head_hidden)}};
}

std::string Join(const FieldMap& fields) {
  std::string out;
  for (const auto& [key, value] : fields) {
    if (!out.empty()) out += ';';
    out += key + '=' + value;
  }
  return out;
}

// Reads `value` into `*field` in the field's own type (see config_text.h).
template <typename T>
Status ParseField(const std::string& key, const std::string& value, T* field) {
  auto parsed = ParseConfigNumber<T>("model config", key, value);
  if (!parsed.ok()) return parsed.status();
  *field = *parsed;
  return Status::Ok();
}

}  // namespace

const char* BackboneName(Backbone backbone) {
  return backbone == Backbone::kResNet18 ? "resnet18" : "cnn";
}

StatusOr<Backbone> ParseBackbone(const std::string& name) {
  if (name == "cnn" || name.empty()) return Backbone::kCnn;
  if (name == "resnet18") return Backbone::kResNet18;
  return InvalidArgumentError("backbone '" + name + "' is unknown (expected cnn or resnet18)");
}

const char* InferencePrecisionName(InferencePrecision precision) {
  return precision == InferencePrecision::kBf16 ? "bf16" : "fp32";
}

StatusOr<InferencePrecision> ParseInferencePrecision(const std::string& name) {
  if (name == "fp32" || name.empty()) return InferencePrecision::kFp32;
  if (name == "bf16") return InferencePrecision::kBf16;
  return InvalidArgumentError("inference precision '" + name +
                              "' is unknown (expected fp32 or bf16)");
}

int CnnOutputSide(int side) {
  // Conv(k5, s3), then three Conv(k3, s2), no padding.
  side = (side - 5) / 3 + 1;
  for (int i = 0; i < 3 && side > 0; ++i) side = side < 3 ? 0 : (side - 3) / 2 + 1;
  return side;
}

Status ModelConfig::Validate() const {
  // Each message starts with the field it is about, so callers can put their prefix in front
  // ("config." in CreateSession).
  const std::string input = std::to_string(input_width) + "x" + std::to_string(input_height);
  for (const auto& [field, side] : {std::pair<const char*, int>{"input_width", input_width},
                                    std::pair<const char*, int>{"input_height", input_height}}) {
    if (side < 1 || side > kMaxInputSide) {
      return InvalidArgumentError(std::string(field) + ": model input " + input +
                                  " is outside 1.." + std::to_string(kMaxInputSide));
    }
    if (backbone == Backbone::kCnn && CnnOutputSide(side) <= 0) {
      return InvalidArgumentError(std::string(field) + ": model input " + input +
                                  " is too small for the cnn backbone (each side must be >= 47)");
    }
    if (backbone == Backbone::kResNet18 && side < 32) {
      return InvalidArgumentError(std::string(field) + ": model input " + input +
                                  " is too small for resnet18 (each side must be >= 32)");
    }
  }
  auto outside = [](const char* field, auto value, const std::string& range) {
    std::ostringstream out;
    out << field << ": " << value << " is outside " << range;
    return InvalidArgumentError(out.str());
  };
  if (ensemble_size < 1 || ensemble_size > kMaxEnsemble) {
    return outside("ensemble_size", ensemble_size, "1.." + std::to_string(kMaxEnsemble));
  }
  if (embedding_dim < 1 || embedding_dim > 4096) {
    return outside("embedding_dim", embedding_dim, "1..4096");
  }
  if (head_hidden < 1 || head_hidden > 4096) return outside("head_hidden", head_hidden, "1..4096");
  if (!(learning_rate > 0.0 && learning_rate < 1.0)) {
    return outside("learning_rate", learning_rate, "(0, 1)");
  }
  if (batch_size < 1 || batch_size > 4096) return outside("batch_size", batch_size, "1..4096");
  if (inference_precision == InferencePrecision::kBf16 && backbone != Backbone::kCnn) {
    return InvalidArgumentError(
        "inference_precision: bf16 needs the cnn backbone (resnet18 infers in fp32)");
  }
  if (!(noise_filter_quantile >= 0.0 && noise_filter_quantile <= 0.5)) {
    return outside("noise_filter_quantile", noise_filter_quantile, "[0, 0.5]");
  }
  if (noise_filter_warmup_updates < 0 || noise_filter_warmup_updates > 100000000) {
    return outside("noise_filter_warmup_updates", noise_filter_warmup_updates, "0..100000000");
  }
  if (relative_shift_pixels < 0 || relative_shift_pixels > 16) {
    return outside("relative_shift_pixels", relative_shift_pixels, "0..16");
  }
  if (!(relative_equal_fraction >= 0.0 && relative_equal_fraction <= 1.0)) {
    return outside("relative_equal_fraction", relative_equal_fraction, "[0, 1]");
  }
  return Status::Ok();
}

std::string ModelConfig::ArchitectureKey() const { return Join(ArchitectureFields(*this)); }

std::string ModelConfig::ToText() const {
  FieldMap fields = ArchitectureFields(*this);
  std::ostringstream lr;
  lr.precision(17);
  lr << learning_rate;
  fields["learning_rate"] = lr.str();
  fields["batch_size"] = std::to_string(batch_size);
  fields["seed"] = std::to_string(seed);
  // Written only when on, so the text (and checkpoints, which carry it) of a config without
  // the filter is what it was before the option existed.
  if (noise_filter_quantile != 0) {
    std::ostringstream quantile;
    quantile.precision(17);
    quantile << noise_filter_quantile;
    fields["noise_filter_quantile"] = quantile.str();
    fields["noise_filter_warmup_updates"] = std::to_string(noise_filter_warmup_updates);
  }
  if (relative_swap_orders) fields["relative_swap_orders"] = "1";
  if (relative_shift_pixels != 0) {
    fields["relative_shift_pixels"] = std::to_string(relative_shift_pixels);
  }
  if (relative_equal_fraction != 0) {
    std::ostringstream fraction;
    fraction.precision(17);
    fraction << relative_equal_fraction;
    fields["relative_equal_fraction"] = fraction.str();
  }
  if (inference_precision != InferencePrecision::kFp32) {
    fields["inference_precision"] = InferencePrecisionName(inference_precision);
  }
  return Join(fields);
}

StatusOr<ModelConfig> ModelConfig::FromText(const std::string& text) {
  ModelConfig config;
  std::istringstream in(text);
  std::string item;
  while (std::getline(in, item, ';')) {
    const size_t eq = item.find('=');
    if (eq == std::string::npos)
      return InvalidArgumentError("model config: '" + item + "' has no '='");
    const std::string key = item.substr(0, eq);
    const std::string value = item.substr(eq + 1);
    if (key == "backbone") {
      auto backbone = ParseBackbone(value);
      if (!backbone.ok()) return backbone.status();
      config.backbone = *backbone;
    } else if (key == "learning_rate") {
      AR3L_RETURN_IF_ERROR(ParseField(key, value, &config.learning_rate));
    } else if (key == "input_width") {
      AR3L_RETURN_IF_ERROR(ParseField(key, value, &config.input_width));
    } else if (key == "input_height") {
      AR3L_RETURN_IF_ERROR(ParseField(key, value, &config.input_height));
    } else if (key == "ensemble_size") {
      AR3L_RETURN_IF_ERROR(ParseField(key, value, &config.ensemble_size));
    } else if (key == "embedding_dim") {
      AR3L_RETURN_IF_ERROR(ParseField(key, value, &config.embedding_dim));
    } else if (key == "head_hidden") {
      AR3L_RETURN_IF_ERROR(ParseField(key, value, &config.head_hidden));
    } else if (key == "batch_size") {
      AR3L_RETURN_IF_ERROR(ParseField(key, value, &config.batch_size));
    } else if (key == "noise_filter_quantile") {
      AR3L_RETURN_IF_ERROR(ParseField(key, value, &config.noise_filter_quantile));
    } else if (key == "noise_filter_warmup_updates") {
      AR3L_RETURN_IF_ERROR(ParseField(key, value, &config.noise_filter_warmup_updates));
    } else if (key == "relative_swap_orders") {
      if (value != "0" && value != "1") {
        return InvalidArgumentError("model config: relative_swap_orders '" + value +
                                    "' is not 0 or 1");
      }
      config.relative_swap_orders = value == "1";
    } else if (key == "relative_shift_pixels") {
      AR3L_RETURN_IF_ERROR(ParseField(key, value, &config.relative_shift_pixels));
    } else if (key == "relative_equal_fraction") {
      AR3L_RETURN_IF_ERROR(ParseField(key, value, &config.relative_equal_fraction));
    } else if (key == "inference_precision") {
      AR3L_ASSIGN_OR_RETURN(config.inference_precision, ParseInferencePrecision(value));
    } else if (key == "seed") {  // uint64, as in the proto: ToText writes all 64 bits
      AR3L_RETURN_IF_ERROR(ParseField(key, value, &config.seed));
    } else {
      return InvalidArgumentError("model config: unknown key '" + key + "'");
    }
  }
  AR3L_RETURN_IF_ERROR(config.Validate());
  return config;
}

std::string ModelConfig::ArchitectureMismatch(const ModelConfig& other,
                                              const std::string& other_name,
                                              const std::string& this_name) const {
  const FieldMap mine = ArchitectureFields(*this);
  const FieldMap theirs = ArchitectureFields(other);
  for (const auto& [key, value] : mine) {
    const std::string& other_value = theirs.at(key);
    if (value != other_value) {
      return key + ": " + other_name + " " + other_value + ", " + this_name + " " + value;
    }
  }
  return {};
}

}  // namespace ar3l::reward

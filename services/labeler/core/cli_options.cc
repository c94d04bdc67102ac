#include "services/labeler/core/cli_options.h"

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <sstream>

namespace ar3l::labeler {
namespace {

StatusOr<std::string> ReadFirstLine(const std::string& path, const std::string& what) {
  std::ifstream in(path);
  if (!in) return InvalidArgumentError(what + ": cannot read " + path);
  std::string line;
  std::getline(in, line);
  line = flags::Trim(line);
  if (line.empty()) return InvalidArgumentError(what + ": the first line of " + path + " is empty");
  return line;
}

const char* DefaultKeyEnv(const std::string& kind) {
  if (kind == "gemini") return "GEMINI_API_KEY";
  if (kind == "openai") return "OPENAI_API_KEY";
  if (kind == "anthropic") return "ANTHROPIC_API_KEY";
  return "";
}

StatusOr<int64_t> FlagInt(const Flag& flag, int64_t min, int64_t max) {
  char* end = nullptr;
  errno = 0;
  const long long value = std::strtoll(flag.value.c_str(), &end, 10);
  if (flag.value.empty() || *end != '\0' || errno != 0 || value < min || value > max) {
    return InvalidArgumentError("--" + flag.name + ": \"" + flag.value +
                                "\" is not an integer in [" + std::to_string(min) + ", " +
                                std::to_string(max) + "]");
  }
  return static_cast<int64_t>(value);
}

StatusOr<double> FlagDouble(const Flag& flag, double min, double max) {
  char* end = nullptr;
  const double value = std::strtod(flag.value.c_str(), &end);
  if (flag.value.empty() || *end != '\0' || !std::isfinite(value) || value < min || value > max) {
    std::ostringstream range;
    range << "[" << min << ", " << max << "]";
    return InvalidArgumentError("--" + flag.name + ": \"" + flag.value + "\" is not a number in " +
                                range.str());
  }
  return value;
}

FlagSet::Setter DoubleFlag(const std::string& name, double min, double max,
                           std::function<void(double)> store) {
  return [name, min, max, store](const std::string& value) -> Status {
    StatusOr<double> parsed = FlagDouble({name, value, ""}, min, max);
    if (!parsed.ok()) return parsed.status();
    store(*parsed);
    return Status::Ok();
  };
}

}  // namespace

flags::Wording LabelerWording(const std::string& unknown_hint) {
  flags::Wording wording;
  wording.config_key = "name";
  wording.config_where_prefix = "--config ";
  wording.unexpected_argument = [](const std::string& arg) {
    return "unexpected argument \"" + arg + "\" (flags start with --)";
  };
  wording.missing_value = [](const std::string& name) { return "--" + name + " needs a value"; };
  wording.unknown_flag = [unknown_hint](const Flag& flag) {
    return "unknown flag --" + flag.name + unknown_hint;
  };
  return wording;
}

FlagSet::Setter IntFlag(const std::string& name, int64_t min, int64_t max,
                        std::function<void(int64_t)> store) {
  return [name, min, max, store](const std::string& value) -> Status {
    StatusOr<int64_t> parsed = FlagInt({name, value, ""}, min, max);
    if (!parsed.ok()) return parsed.status();
    store(*parsed);
    return Status::Ok();
  };
}

FlagSet::Setter TextFlag(std::string* field) {
  return [field](const std::string& value) {
    *field = value;
    return Status::Ok();
  };
}

CommonFlags::CommonFlags(FlagSet* set) {
  set->Add("backend", [this](const std::string& kind) {
    if (backends_.back().any_flag) backends_.emplace_back();
    backends_.back().config.kind = kind;
    backends_.back().any_flag = true;
    return Status::Ok();
  });
  // A flag of the current backend (the last --backend, or the first one before any).
  auto backend = [this, set](const std::string& name,
                             std::function<Status(PendingBackend&, const std::string&)> apply) {
    set->Add(name, [this, apply](const std::string& value) -> Status {
      AR3L_RETURN_IF_ERROR(apply(backends_.back(), value));
      backends_.back().any_flag = true;
      return Status::Ok();
    });
  };
  auto text = [&](const std::string& name, std::string BackendConfig::*field) {
    backend(name, [field](PendingBackend& b, const std::string& value) {
      b.config.*field = value;
      return Status::Ok();
    });
  };
  auto number = [&](const std::string& name, double min, double max, auto store) {
    backend(name, [=](PendingBackend& b, const std::string& value) {
      return DoubleFlag(name, min, max, [&](double v) { store(b.config, v); })(value);
    });
  };
  auto integer = [&](const std::string& name, int64_t min, int64_t max, auto store) {
    backend(name, [=](PendingBackend& b, const std::string& value) {
      return IntFlag(name, min, max, [&](int64_t v) { store(b.config, v); })(value);
    });
  };
  using ms = std::chrono::milliseconds;
  text("model", &BackendConfig::model);
  text("base-url", &BackendConfig::base_url);
  backend("prompt", [](PendingBackend& b, const std::string& value) -> Status {
    StatusOr<PromptStyle> style = ParsePromptStyle(value);
    if (!style.ok()) return InvalidArgumentError("--prompt: " + style.status().message());
    b.config.prompt_style = *style;
    return Status::Ok();
  });
  backend("api-key-env", [](PendingBackend& b, const std::string& value) {
    b.key_env = value;
    return Status::Ok();
  });
  backend("api-key-file", [](PendingBackend& b, const std::string& value) {
    b.key_file = value;
    return Status::Ok();
  });
  integer("max-output-tokens", 1, 65536,
          [](BackendConfig& c, int64_t v) { c.max_output_tokens = static_cast<int>(v); });
  number("temperature", 0, 2, [](BackendConfig& c, double v) { c.temperature = v; });
  text("system-prompt", &BackendConfig::system_prompt);
  text("image-detail", &BackendConfig::image_detail);
  number("requests-per-minute", 0, 1e9,
         [](BackendConfig& c, double v) { c.requests_per_minute = v; });
  number("tokens-per-minute", 0, 1e12, [](BackendConfig& c, double v) { c.tokens_per_minute = v; });
  integer("max-attempts", 1, 100,
          [](BackendConfig& c, int64_t v) { c.retry.max_attempts = static_cast<int>(v); });
  integer("initial-backoff-ms", 0, 600'000,
          [](BackendConfig& c, int64_t v) { c.retry.initial_backoff = ms(v); });
  integer("max-backoff-ms", 0, 3'600'000,
          [](BackendConfig& c, int64_t v) { c.retry.max_backoff = ms(v); });
  integer("max-retry-hint-ms", 0, 3'600'000,
          [](BackendConfig& c, int64_t v) { c.retry.max_server_hint = ms(v); });
  integer("timeout-ms", 1, 3'600'000,
          [](BackendConfig& c, int64_t v) { c.http.total_timeout = ms(v); });
  integer("connect-timeout-ms", 1, 600'000,
          [](BackendConfig& c, int64_t v) { c.http.connect_timeout = ms(v); });
  integer("max-response-bytes", 1024, 1 << 30,
          [](BackendConfig& c, int64_t v) { c.http.max_response_bytes = static_cast<size_t>(v); });
  backend("ca-file", [](PendingBackend& b, const std::string& value) {
    b.config.http.ca_file = value;
    return Status::Ok();
  });
  number("scripted-beta", 0, 1e9, [](BackendConfig& c, double v) { c.scripted.beta = v; });
  number("scripted-mistake", 0, 1, [](BackendConfig& c, double v) { c.scripted.mistake = v; });
  number("scripted-equal-margin", 0, 1e18,
         [](BackendConfig& c, double v) { c.scripted.equal_margin = v; });
  number("scripted-skip-below", -1e18, 1e18,
         [](BackendConfig& c, double v) { c.scripted.skip_below = v; });
  number("scripted-cyclic-period", 0, 1e18,
         [](BackendConfig& c, double v) { c.scripted.cyclic_period = v; });
  integer("scripted-seed", 0, INT64_MAX,
          [](BackendConfig& c, int64_t v) { c.scripted.seed = static_cast<uint64_t>(v); });

  LabelerOptions& l = options_.labeler;
  set->Add("max-image-side", IntFlag("max-image-side", 0, 16384, [&l](int64_t v) {
             l.max_image_side = static_cast<uint32_t>(v);
           }));
  set->Add("image-encoding", [&l](const std::string& value) -> Status {
    if (value == "png")
      l.reencode_as = ImageEncoding::kPng;
    else if (value == "jpeg")
      l.reencode_as = ImageEncoding::kJpeg;
    else
      return InvalidArgumentError("--image-encoding: expected png or jpeg");
    return Status::Ok();
  });
  set->Add("jpeg-quality", IntFlag("jpeg-quality", 1, 100,
                                   [&l](int64_t v) { l.jpeg_quality = static_cast<int>(v); }));
  set->Add("max-queries", IntFlag("max-queries", 0, INT64_MAX,
                                  [&l](int64_t v) { l.max_queries = static_cast<uint64_t>(v); }));
  set->Add("max-tokens", IntFlag("max-tokens", 0, INT64_MAX,
                                 [&l](int64_t v) { l.max_tokens = static_cast<uint64_t>(v); }));
  set->Add("db", TextFlag(&options_.db));
  set->AddSwitch("double-check", [&l](const std::string& value) -> Status {
    // A config file says "double-check = true"; anything but a clear yes or no is a mistake
    // worth stopping for (a silent "off" would halve the cost and the label quality unseen).
    if (value == "true" || value == "false") {
      l.double_check = value == "true";
      return Status::Ok();
    }
    return InvalidArgumentError("--double-check: \"" + value +
                                "\" is not true or false (the bare flag means true)");
  });
}

StatusOr<CommonOptions> CommonFlags::Finish() {
  for (PendingBackend& pending : backends_) {
    BackendConfig& config = pending.config;
    if (config.kind != "scripted" && !pending.key_file.empty()) {
      StatusOr<std::string> key = ReadFirstLine(pending.key_file, "--api-key-file");
      if (!key.ok()) return key.status();
      config.api_key = *key;
    } else if (config.kind != "scripted") {
      const std::string env =
          pending.key_env.empty() ? DefaultKeyEnv(config.kind) : pending.key_env;
      const char* value = std::getenv(env.c_str());
      if (value != nullptr && *value != '\0') {
        config.api_key = flags::Trim(value);
      } else if (!pending.key_env.empty()) {
        return InvalidArgumentError("backend " + config.kind + ": --api-key-env " + env +
                                    " is not set in the environment");
      } else if (config.base_url.empty()) {
        return InvalidArgumentError("backend " + config.kind + ": no API key (set " + env +
                                    ", or pass --api-key-env VAR or --api-key-file PATH)");
      }  // else: a local OpenAI-compatible server may need none
    }
    AR3L_RETURN_IF_ERROR(ValidateBackendConfig(config));
    options_.backends.push_back(std::move(config));
  }
  backends_.clear();
  return std::move(options_);
}

StatusOr<CommonOptions> ParseCommonOptions(const std::vector<Flag>& flags,
                                           std::vector<Flag>* rest) {
  FlagSet set(LabelerWording());
  CommonFlags common(&set);
  AR3L_RETURN_IF_ERROR(set.Apply(flags, rest));
  return common.Finish();
}

std::string CommonOptionsHelp() {
  return R"(Backends (repeat --backend for several; the flags after one apply to it):
  --backend KIND            gemini | openai | anthropic | scripted (default scripted)
  --model NAME              VLM model, e.g. gemini-2.0-flash, gpt-4.1-nano, claude-sonnet-4-5
  --base-url URL            API endpoint (proxies, vLLM/Ollama/LM Studio); default: the provider's
  --prompt STYLE            S1 | S2 | S2+CoT | S1_2 | S2_2 (default S1)
  --api-key-env VAR         environment variable holding the key (default GEMINI_API_KEY,
                            OPENAI_API_KEY or ANTHROPIC_API_KEY)
  --api-key-file PATH       file whose first line is the key
  --max-output-tokens N     per turn (default 512)
  --temperature T           default 0
  --system-prompt TEXT      default none (the paper sends none)
  --image-detail D          OpenAI image detail low | high | auto (default: not sent)
  --requests-per-minute N   rate limit (default 0 = none)
  --tokens-per-minute N     rate limit on input + output tokens (default 0 = none)
  --max-attempts N          HTTP attempts per turn, retries included (default 6)
  --initial-backoff-ms MS   first backoff cap, doubled per retry (default 500)
  --max-backoff-ms MS       backoff cap (default 8000)
  --max-retry-hint-ms MS    longest server retry hint honoured (default 60000)
  --timeout-ms MS           total time per HTTP attempt (default 120000)
  --connect-timeout-ms MS   default 10000
  --max-response-bytes N    cap on a reply's body once decompressed; longer fails the query
                            (default 16777216 = 16 MiB; 1024..1073741824)
  --ca-file PEM             extra CA bundle; TLS verification is always on
  --scripted-beta B         Bradley-Terry temperature (default 0 = rational)
  --scripted-mistake P      flip probability (default 0)
  --scripted-equal-margin D |gt2-gt1| below D labels -1 (default 0 = off)
  --scripted-skip-below X   skip pairs whose scores are both below X (default off)
  --scripted-cyclic-period P  ground truth is a phase on a cycle of P (RingWorld: 12)
  --scripted-seed N         default 1
Labeler:
  --max-image-side N        shrink images sent to a VLM to this longer side (default 512; 0 = keep)
  --image-encoding E        png | jpeg for re-encoded images (default png)
  --jpeg-quality Q          default 90
  --max-queries N           VLM query budget (default 0 = none)
  --max-tokens N            token budget, input + output (default 0 = none)
  --db PATH                 response cache and batch results (default ./ar3l-labeler.db; off = none)
  --double-check            ask every pair in both orders, keep the label only when the answers
                            agree after swapping; otherwise no label ("inconsistent: ...").
                            Two conversations per pair (default off)
  --config FILE             name = value lines, read before the other flags
)";
}

}  // namespace ar3l::labeler

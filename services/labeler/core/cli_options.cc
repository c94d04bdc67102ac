#include "services/labeler/core/cli_options.h"

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <set>
#include <sstream>

namespace ar3l::labeler {
namespace {

std::string Trim(const std::string& text) {
  const size_t begin = text.find_first_not_of(" \t\r");
  if (begin == std::string::npos) return "";
  const size_t end = text.find_last_not_of(" \t\r");
  return text.substr(begin, end - begin + 1);
}

StatusOr<std::vector<Flag>> ReadConfigFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) return InvalidArgumentError("--config: cannot read " + path);
  std::vector<Flag> flags;
  std::string line;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    const size_t hash = line.find('#');
    if (hash != std::string::npos) line.resize(hash);
    line = Trim(line);
    if (line.empty()) continue;
    const size_t eq = line.find('=');
    if (eq == std::string::npos) {
      return InvalidArgumentError("--config " + path + ":" + std::to_string(number) +
                                  ": expected name = value");
    }
    flags.push_back({Trim(line.substr(0, eq)), Trim(line.substr(eq + 1))});
  }
  return flags;
}

StatusOr<std::string> ReadFirstLine(const std::string& path, const std::string& what) {
  std::ifstream in(path);
  if (!in) return InvalidArgumentError(what + ": cannot read " + path);
  std::string line;
  std::getline(in, line);
  line = Trim(line);
  if (line.empty()) return InvalidArgumentError(what + ": the first line of " + path + " is empty");
  return line;
}

const char* DefaultKeyEnv(const std::string& kind) {
  if (kind == "gemini") return "GEMINI_API_KEY";
  if (kind == "openai") return "OPENAI_API_KEY";
  if (kind == "anthropic") return "ANTHROPIC_API_KEY";
  return "";
}

struct PendingBackend {
  BackendConfig config;
  std::string key_env;
  std::string key_file;
  bool any_flag = false;
};

Status ResolveKey(PendingBackend& pending) {
  BackendConfig& config = pending.config;
  if (config.kind == "scripted") return Status::Ok();
  if (!pending.key_file.empty()) {
    StatusOr<std::string> key = ReadFirstLine(pending.key_file, "--api-key-file");
    if (!key.ok()) return key.status();
    config.api_key = *key;
    return Status::Ok();
  }
  const std::string env = pending.key_env.empty() ? DefaultKeyEnv(config.kind) : pending.key_env;
  const char* value = std::getenv(env.c_str());
  if (value != nullptr && *value != '\0') {
    config.api_key = Trim(value);
    return Status::Ok();
  }
  if (!pending.key_env.empty()) {
    return InvalidArgumentError("backend " + config.kind + ": --api-key-env " + env +
                                " is not set in the environment");
  }
  if (config.base_url.empty()) {
    return InvalidArgumentError("backend " + config.kind + ": no API key (set " + env +
                                ", or pass --api-key-env VAR or --api-key-file PATH)");
  }
  return Status::Ok();  // a local OpenAI-compatible server may need none
}

}  // namespace

StatusOr<int64_t> FlagInt(const Flag& flag, int64_t min, int64_t max) {
  char* end = nullptr;
  errno = 0;
  const long long value = std::strtoll(flag.value.c_str(), &end, 10);
  if (flag.value.empty() || *end != '\0' || errno != 0 || value < min || value > max) {
    return InvalidArgumentError("--" + flag.name + ": \"" + flag.value + "\" is not an integer in [" +
                                std::to_string(min) + ", " + std::to_string(max) + "]");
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

StatusOr<bool> FlagBool(const Flag& flag) {
  if (flag.value == "true" || flag.value == "1" || flag.value == "yes") return true;
  if (flag.value == "false" || flag.value == "0" || flag.value == "no") return false;
  return InvalidArgumentError("--" + flag.name + ": \"" + flag.value + "\" is not true or false");
}

StatusOr<std::vector<Flag>> ParseFlags(const std::vector<std::string>& args,
                                       const std::vector<std::string>& boolean_flags) {
  const std::set<std::string> booleans(boolean_flags.begin(), boolean_flags.end());
  std::vector<Flag> flags;
  std::vector<Flag> from_config;
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& arg = args[i];
    if (arg.rfind("--", 0) != 0 || arg.size() == 2) {
      return InvalidArgumentError("unexpected argument \"" + arg + "\" (flags start with --)");
    }
    Flag flag;
    const size_t eq = arg.find('=');
    if (eq != std::string::npos) {
      flag = {arg.substr(2, eq - 2), arg.substr(eq + 1)};
    } else {
      flag.name = arg.substr(2);
      if (booleans.count(flag.name)) {
        flag.value = "true";
      } else {
        if (i + 1 >= args.size()) return InvalidArgumentError("--" + flag.name + " needs a value");
        flag.value = args[++i];
      }
    }
    if (flag.name == "config") {
      StatusOr<std::vector<Flag>> file = ReadConfigFile(flag.value);
      if (!file.ok()) return file.status();
      from_config.insert(from_config.end(), file->begin(), file->end());
      continue;
    }
    flags.push_back(std::move(flag));
  }
  from_config.insert(from_config.end(), flags.begin(), flags.end());
  return from_config;
}

StatusOr<CommonOptions> ParseCommonOptions(const std::vector<Flag>& flags, std::vector<Flag>* rest) {
  CommonOptions options;
  std::vector<PendingBackend> backends(1);
  auto current = [&]() -> PendingBackend& { return backends.back(); };
  for (const Flag& flag : flags) {
    const std::string& name = flag.name;
    BackendConfig& b = current().config;
    auto set_int = [&](auto& field, int64_t min, int64_t max) -> Status {
      StatusOr<int64_t> value = FlagInt(flag, min, max);
      if (!value.ok()) return value.status();
      field = static_cast<std::remove_reference_t<decltype(field)>>(*value);
      return Status::Ok();
    };
    auto set_double = [&](double& field, double min, double max) -> Status {
      StatusOr<double> value = FlagDouble(flag, min, max);
      if (!value.ok()) return value.status();
      field = *value;
      return Status::Ok();
    };
    auto set_ms = [&](std::chrono::milliseconds& field, int64_t min, int64_t max) -> Status {
      int64_t value = 0;
      AR3L_RETURN_IF_ERROR(set_int(value, min, max));
      field = std::chrono::milliseconds(value);
      return Status::Ok();
    };
    Status status = Status::Ok();
    if (name == "backend") {
      if (current().any_flag) backends.emplace_back();
      current().config.kind = flag.value;
      current().any_flag = true;
      continue;
    }
    bool backend_flag = true;
    if (name == "model") b.model = flag.value;
    else if (name == "base-url") b.base_url = flag.value;
    else if (name == "prompt") {
      StatusOr<PromptStyle> style = ParsePromptStyle(flag.value);
      if (!style.ok()) return InvalidArgumentError("--prompt: " + style.status().message());
      b.prompt_style = *style;
    } else if (name == "api-key-env") current().key_env = flag.value;
    else if (name == "api-key-file") current().key_file = flag.value;
    else if (name == "max-output-tokens") status = set_int(b.max_output_tokens, 1, 65536);
    else if (name == "temperature") status = set_double(b.temperature, 0, 2);
    else if (name == "system-prompt") b.system_prompt = flag.value;
    else if (name == "image-detail") b.image_detail = flag.value;
    else if (name == "requests-per-minute") status = set_double(b.requests_per_minute, 0, 1e9);
    else if (name == "tokens-per-minute") status = set_double(b.tokens_per_minute, 0, 1e12);
    else if (name == "max-attempts") status = set_int(b.retry.max_attempts, 1, 100);
    else if (name == "initial-backoff-ms") status = set_ms(b.retry.initial_backoff, 0, 600'000);
    else if (name == "max-backoff-ms") status = set_ms(b.retry.max_backoff, 0, 3'600'000);
    else if (name == "max-retry-hint-ms") status = set_ms(b.retry.max_server_hint, 0, 3'600'000);
    else if (name == "timeout-ms") status = set_ms(b.http.total_timeout, 1, 3'600'000);
    else if (name == "connect-timeout-ms") status = set_ms(b.http.connect_timeout, 1, 600'000);
    else if (name == "max-response-bytes")
      status = set_int(b.http.max_response_bytes, 1024, 1 << 30);
    else if (name == "ca-file") b.http.ca_file = flag.value;
    else if (name == "scripted-beta") status = set_double(b.scripted.beta, 0, 1e9);
    else if (name == "scripted-mistake") status = set_double(b.scripted.mistake, 0, 1);
    else if (name == "scripted-equal-margin") status = set_double(b.scripted.equal_margin, 0, 1e18);
    else if (name == "scripted-skip-below") {
      double value = 0;
      status = set_double(value, -1e18, 1e18);
      b.scripted.skip_below = value;
    } else if (name == "scripted-cyclic-period") status = set_double(b.scripted.cyclic_period, 0, 1e18);
    else if (name == "scripted-seed") {
      int64_t seed = 0;
      status = set_int(seed, 0, INT64_MAX);
      b.scripted.seed = static_cast<uint64_t>(seed);
    } else {
      backend_flag = false;
    }
    if (backend_flag) {
      AR3L_RETURN_IF_ERROR(status);
      current().any_flag = true;
      continue;
    }
    LabelerOptions& l = options.labeler;
    bool common_flag = true;
    if (name == "max-image-side") {
      int64_t side = 0;
      status = set_int(side, 0, 16384);
      l.max_image_side = static_cast<uint32_t>(side);
    } else if (name == "image-encoding") {
      if (flag.value == "png") l.reencode_as = ImageEncoding::kPng;
      else if (flag.value == "jpeg") l.reencode_as = ImageEncoding::kJpeg;
      else status = InvalidArgumentError("--image-encoding: expected png or jpeg");
    } else if (name == "jpeg-quality") status = set_int(l.jpeg_quality, 1, 100);
    else if (name == "max-queries") {
      int64_t value = 0;
      status = set_int(value, 0, INT64_MAX);
      l.max_queries = static_cast<uint64_t>(value);
    } else if (name == "max-tokens") {
      int64_t value = 0;
      status = set_int(value, 0, INT64_MAX);
      l.max_tokens = static_cast<uint64_t>(value);
    } else if (name == "db") options.db = flag.value;
    else common_flag = false;
    AR3L_RETURN_IF_ERROR(status);
    if (!common_flag) rest->push_back(flag);
  }
  for (PendingBackend& pending : backends) {
    AR3L_RETURN_IF_ERROR(ResolveKey(pending));
    AR3L_RETURN_IF_ERROR(ValidateBackendConfig(pending.config));
    options.backends.push_back(std::move(pending.config));
  }
  return options;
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
  --config FILE             name = value lines, read before the other flags
)";
}

}  // namespace ar3l::labeler

#include "services/labeler/core/labeler.h"

#include <chrono>
#include <cmath>
#include <nlohmann/json.hpp>

#include "common/codec.h"
#include "services/labeler/core/answer_parser.h"
#include "services/labeler/core/double_check.h"
#include "storage/database.h"

namespace ar3l::labeler {
namespace {

using nlohmann::json;

int64_t NowUnixMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

const char* MimeOf(ImageEncoding encoding) {
  return encoding == ImageEncoding::kJpeg ? "image/jpeg" : "image/png";
}

Status ValidateGoal(const std::string& goal, size_t max_bytes) {
  if (goal.empty()) return InvalidArgumentError("goal: must not be empty");
  if (goal.size() > max_bytes) {
    return InvalidArgumentError("goal: " + std::to_string(goal.size()) + " bytes, more than " +
                                std::to_string(max_bytes));
  }
  if (goal.find_first_of("\r\n") != std::string::npos) {
    return InvalidArgumentError("goal: must be one line");
  }
  return Status::Ok();
}

// The cached value: every model turn's text, so a hit is parsed exactly like a fresh answer.
std::string EncodeCachedAnswer(const PairAnswer& answer) {
  return json{{"raw_answers", answer.raw_answers},
              {"invalid_reason", answer.label ? "" : answer.invalid_reason},
              {"attempts", answer.attempts}}
      .dump();
}

bool DecodeCachedAnswer(const std::string& text, PairAnswer& answer) {
  const json value = json::parse(text, nullptr, false);
  if (!value.is_object() || !value.contains("raw_answers") || !value["raw_answers"].is_array()) {
    return false;
  }
  for (const json& item : value["raw_answers"]) {
    if (!item.is_string()) return false;
    answer.raw_answers.push_back(item.get<std::string>());
  }
  answer.invalid_reason = value.value("invalid_reason", "");
  return !answer.raw_answers.empty();
}

}  // namespace

StatusOr<std::unique_ptr<Labeler>> Labeler::Create(LabelerOptions options,
                                                   std::vector<BackendConfig> configs,
                                                   storage::Database* cache) {
  if (configs.empty()) return InvalidArgumentError("at least one backend is required");
  std::vector<std::unique_ptr<Backend>> backends;
  for (BackendConfig& config : configs) {
    for (const auto& existing : backends) {
      if (existing->config().kind == config.kind) {
        return InvalidArgumentError("backend " + config.kind + " configured twice");
      }
    }
    StatusOr<std::unique_ptr<Backend>> backend = MakeBackend(std::move(config));
    if (!backend.ok()) return backend.status();
    backends.push_back(std::move(*backend));
  }
  if (options.jpeg_quality < 1 || options.jpeg_quality > 100) {
    return InvalidArgumentError("jpeg quality must be in [1, 100]");
  }
  if (options.reencode_as == ImageEncoding::kRawRgb8) {
    return InvalidArgumentError("images for a VLM are re-encoded as png or jpeg, not raw");
  }
  return std::unique_ptr<Labeler>(new Labeler(std::move(options), std::move(backends), cache));
}

Labeler::Labeler(LabelerOptions options, std::vector<std::unique_ptr<Backend>> backends,
                 storage::Database* cache)
    : options_(std::move(options)),
      backends_(std::move(backends)),
      cache_(cache),
      budget_(options_.max_queries, options_.max_tokens),
      start_unix_ms_(NowUnixMs()) {}

const Backend* Labeler::FindBackend(const std::string& kind) const {
  for (const auto& backend : backends_) {
    if (backend->config().kind == kind) return backend.get();
  }
  return nullptr;
}

void Labeler::WakeAll() {
  for (const auto& backend : backends_) backend->WakeAll();
}

std::string Labeler::CacheKey(const BackendConfig& backend, PromptStyle style,
                              const std::string& goal, const VlmImage& first,
                              const VlmImage& second) {
  const json parameters = {{"max_output_tokens", backend.max_output_tokens},
                           {"temperature", backend.temperature},
                           {"system_prompt", backend.system_prompt},
                           {"image_detail", backend.image_detail}};
  const json key = {{"v", 1},
                    {"backend", backend.kind},
                    {"model", backend.model},
                    {"base_url", backend.base_url},
                    {"prompt_style", PromptStyleName(style)},
                    {"goal", goal},
                    {"parameters", parameters},
                    {"first", {{"mime", first.mime_type}, {"sha256", Sha256Hex(first.bytes)}}},
                    {"second", {{"mime", second.mime_type}, {"sha256", Sha256Hex(second.bytes)}}}};
  return Sha256Hex(key.dump());
}

StatusOr<VlmImage> Labeler::PrepareImage(const ImageView& image, const char* which) const {
  auto named = [which](const Status& status) {
    return Status(status.code(), std::string(which) + ": " + status.message());
  };
  if (image.data == nullptr || image.size == 0)
    return InvalidArgumentError(std::string(which) + ": empty image");
  if (image.encoding != ImageEncoding::kRawRgb8) {
    StatusOr<ImageSize> size = ProbeImageSize(image.data, image.size, image.encoding);
    if (!size.ok()) return named(size.status());
    const uint32_t longer = std::max(size->width, size->height);
    if (longer <= options_.decode_limits.max_side &&
        uint64_t(size->width) * size->height <= options_.decode_limits.max_pixels &&
        (options_.max_image_side == 0 || longer <= options_.max_image_side)) {
      // Already an encoding every API accepts, and small enough: send it as it is (so the
      // cache key is the file's own hash and nothing is recompressed). The header probe has
      // checked signature and size; a body damaged past the header is the API's to refuse
      // (a failed query, never a label), which saves a full decode per image.
      return VlmImage{MimeOf(image.encoding),
                      std::string(reinterpret_cast<const char*>(image.data), image.size)};
    }
  }
  StatusOr<cv::Mat> rgb = DecodeRgb(image, options_.decode_limits);
  if (!rgb.ok()) return named(rgb.status());
  StatusOr<std::string> encoded =
      EncodeRgb(*rgb, options_.reencode_as, options_.jpeg_quality, options_.max_image_side);
  if (!encoded.ok()) return named(encoded.status());
  return VlmImage{MimeOf(options_.reencode_as), std::move(*encoded)};
}

bool Labeler::FromCache(const std::string& key, PromptStyle style, PairResult& result) {
  StatusOr<std::optional<storage::VlmCacheEntry>> hit = cache_->vlm_cache().Get(key);
  // A cache read error is not the caller's problem: the backend is asked instead.
  if (!hit.ok() || !hit->has_value()) return false;
  PairAnswer cached;
  if (!DecodeCachedAnswer((*hit)->answer, cached)) return false;
  result.raw_answers = cached.raw_answers;
  if (cached.invalid_reason.rfind("safety block", 0) == 0) {
    result.invalid_reason = cached.invalid_reason;
  } else {
    const ParsedAnswer parsed = ParseAnswer(result.raw_answers.back(), style);
    result.label = parsed.label;
    result.invalid_reason = parsed.invalid_reason;
  }
  result.input_tokens = static_cast<uint32_t>((*hit)->input_tokens);
  result.output_tokens = static_cast<uint32_t>((*hit)->output_tokens);
  result.cached = true;
  return true;
}

Labeler::InFlightTicket Labeler::TakeTicket(const std::string& key,
                                            const std::atomic<bool>* cancel) {
  MutexLock lock(&in_flight_mutex_);
  auto it = in_flight_keys_.find(key);
  if (it == in_flight_keys_.end()) {
    in_flight_keys_.insert(key);
    return InFlightTicket(this, key, /*owner=*/true);
  }
  // Someone else asks this pair right now: wait until they are done (or we are cancelled).
  while (in_flight_keys_.count(key) > 0 && !(cancel != nullptr && cancel->load())) {
    in_flight_done_.WaitFor(&in_flight_mutex_, std::chrono::milliseconds(100), [&] {
      in_flight_mutex_.AssertHeld();
      return in_flight_keys_.count(key) == 0;
    });
  }
  return InFlightTicket(nullptr, key, /*owner=*/false);
}

Labeler::InFlightTicket::~InFlightTicket() {
  if (labeler_ == nullptr) return;
  {
    MutexLock lock(&labeler_->in_flight_mutex_);
    labeler_->in_flight_keys_.erase(key);
  }
  labeler_->in_flight_done_.SignalAll();
}

void Labeler::CountLabel(const PairResult& result) {
  if (!result.label) return;
  if (*result.label == 1)
    counters_.labels_second_better.fetch_add(1);
  else if (*result.label == 0)
    counters_.labels_first_better.fetch_add(1);
  else
    counters_.labels_equal.fetch_add(1);
}

StatusOr<Labeler::PreparedPair> Labeler::Prepare(const PairRequest& request) const {
  AR3L_RETURN_IF_ERROR(ValidateGoal(request.goal, options_.max_goal_bytes));
  PreparedPair pair;
  pair.backend = backends_.front().get();
  if (!request.backend.empty()) {
    pair.backend = nullptr;
    for (const auto& candidate : backends_) {
      if (candidate->config().kind == request.backend) pair.backend = candidate.get();
    }
    if (pair.backend == nullptr) {
      return InvalidArgumentError("backend: this labeler has no backend \"" + request.backend +
                                  "\"");
    }
  }
  pair.style = pair.backend->config().prompt_style;
  if (!request.prompt_style.empty()) {
    StatusOr<PromptStyle> parsed = ParsePromptStyle(request.prompt_style);
    if (!parsed.ok())
      return Status(parsed.status().code(), "prompt_style: " + parsed.status().message());
    pair.style = *parsed;
  }
  for (const auto& [name, value] :
       {std::pair{"ground_truth_first", request.ground_truth_first},
        std::pair{"ground_truth_second", request.ground_truth_second}}) {
    if (value && !std::isfinite(*value))
      return InvalidArgumentError(std::string(name) + ": not finite");
  }
  AR3L_ASSIGN_OR_RETURN(pair.first, PrepareImage(request.first, "first"));
  AR3L_ASSIGN_OR_RETURN(pair.second, PrepareImage(request.second, "second"));
  return pair;
}

StatusOr<PairResult> Labeler::LabelPair(const PairRequest& request) {
  AR3L_ASSIGN_OR_RETURN(const PreparedPair pair, Prepare(request));
  counters_.in_flight.fetch_add(1);
  struct InFlight {
    std::atomic<int64_t>& gauge;
    ~InFlight() { gauge.fetch_sub(1); }
  } in_flight{counters_.in_flight};

  StatusOr<PairResult> result = AskOnce(request, pair, /*swapped=*/false);
  if (result.ok() && options_.double_check) {
    result = DoubleCheck(request, pair, std::move(*result));
  }
  if (result.ok()) CountLabel(*result);
  return result;
}

StatusOr<PairResult> Labeler::DoubleCheck(const PairRequest& request, const PreparedPair& pair,
                                          PairResult asked) {
  // An answer without a label gives the pair none whatever the other order says: do not pay
  // for the second conversation.
  if (!asked.label) return MarkOrder(std::move(asked), /*swapped=*/false);
  AR3L_ASSIGN_OR_RETURN(const PairResult swapped, AskOnce(request, pair, /*swapped=*/true));
  if (!swapped.label) return SwappedInvalid(asked, swapped);
  PairResult combined = CombineOrders(asked, swapped);
  if (combined.inconsistent) counters_.inconsistent_answers.fetch_add(1);
  return combined;
}

StatusOr<PairResult> Labeler::AskOnce(const PairRequest& request, const PreparedPair& pair,
                                      bool swapped) {
  Backend* backend = pair.backend;
  const BackendConfig& config = backend->config();
  const PromptStyle style = pair.style;
  const VlmImage& first = swapped ? pair.second : pair.first;
  const VlmImage& second = swapped ? pair.first : pair.second;
  PairResult result;
  result.source_backend = config.kind;
  result.model = config.model;
  result.prompt_style = PromptStyleName(style);
  const bool is_vlm = config.kind != "scripted";
  const bool use_cache = is_vlm && cache_ != nullptr;
  // The swapped question has its own key (the images' hashes in the other order), so both
  // conversations are cached and a rerun asks neither.
  const std::string key =
      use_cache ? CacheKey(config, style, request.goal, first, second) : std::string();
  std::optional<InFlightTicket> ticket;
  if (use_cache && !request.bypass_cache) {
    // The same pair asked twice at once is asked of the VLM once: later callers wait for the
    // first one's answer and take it from the cache.
    while (true) {
      if (FromCache(key, style, result)) {
        counters_.cache_hits.fetch_add(1);
        return result;
      }
      ticket.reset();
      ticket.emplace(TakeTicket(key, request.cancel));
      if (ticket->owner) break;
      if (request.cancel != nullptr && request.cancel->load()) {
        return CancelledError("cancelled while an identical pair was being labelled");
      }
    }
  }
  if (use_cache) counters_.cache_misses.fetch_add(1);
  if (is_vlm && !budget_.TryStartQuery()) {
    return ResourceExhaustedError("budget exhausted: " + budget_.reason());
  }

  PairTask task;
  task.goal = request.goal;
  task.first = &first;
  task.second = &second;
  task.prompt_style = style;
  task.ground_truth_first = swapped ? request.ground_truth_second : request.ground_truth_first;
  task.ground_truth_second = swapped ? request.ground_truth_first : request.ground_truth_second;
  task.cancel = request.cancel;
  task.budget = &budget_;
  const auto started = std::chrono::steady_clock::now();
  StatusOr<PairAnswer> answer = backend->Ask(task);
  result.latency_ms = static_cast<uint32_t>(std::chrono::duration_cast<std::chrono::milliseconds>(
                                                std::chrono::steady_clock::now() - started)
                                                .count());
  if (!answer.ok()) {
    backend->counters().failures.fetch_add(1);
    return answer.status();
  }
  result.label = answer->label;
  result.invalid_reason = answer->invalid_reason;
  result.raw_answers = answer->raw_answers;
  result.input_tokens = answer->input_tokens;
  result.output_tokens = answer->output_tokens;
  result.attempts = answer->attempts;
  backend->counters().latency_ms_sum.fetch_add(result.latency_ms);
  (result.label ? backend->counters().labels : backend->counters().invalid_answers).fetch_add(1);
  if (use_cache) {
    storage::VlmCacheEntry entry;
    entry.answer = EncodeCachedAnswer(*answer);
    entry.backend = config.kind;
    entry.model = config.model;
    entry.input_tokens = answer->input_tokens;
    entry.output_tokens = answer->output_tokens;
    // A failed cache write costs a repeat query later, not this label.
    (void)cache_->vlm_cache().Put(key, entry, NowUnixMs());
  }
  return result;
}

}  // namespace ar3l::labeler

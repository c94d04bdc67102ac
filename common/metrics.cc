#include "common/metrics.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <exception>
#include <utility>

namespace ar3l {
namespace {

// Adds `delta` to an atomic double (fetch_add on floating types is C++20).
void AtomicAdd(std::atomic<double>* target, double delta) {
  double current = target->load(std::memory_order_relaxed);
  while (!target->compare_exchange_weak(current, current + delta, std::memory_order_relaxed)) {
  }
}

bool IsAsciiLetter(char c) { return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z'); }
bool IsAsciiDigit(char c) { return c >= '0' && c <= '9'; }

// Length of the valid UTF-8 sequence at s[i], or 0 if the bytes there are not one.
size_t Utf8SequenceLength(std::string_view s, size_t i) {
  const auto byte = [&](size_t k) { return static_cast<unsigned char>(s[k]); };
  const unsigned char lead = byte(i);
  if (lead < 0x80) return 1;
  size_t length = 0;
  unsigned char min_second = 0x80;
  unsigned char max_second = 0xBF;
  if (lead >= 0xC2 && lead <= 0xDF) {
    length = 2;
  } else if (lead >= 0xE0 && lead <= 0xEF) {
    length = 3;
    if (lead == 0xE0) min_second = 0xA0;  // overlong
    if (lead == 0xED) max_second = 0x9F;  // surrogates
  } else if (lead >= 0xF0 && lead <= 0xF4) {
    length = 4;
    if (lead == 0xF0) min_second = 0x90;  // overlong
    if (lead == 0xF4) max_second = 0x8F;  // above U+10FFFF
  } else {
    return 0;
  }
  if (i + length > s.size()) return 0;
  if (byte(i + 1) < min_second || byte(i + 1) > max_second) return 0;
  for (size_t k = 2; k < length; ++k) {
    if (byte(i + k) < 0x80 || byte(i + k) > 0xBF) return 0;
  }
  return length;
}

// Escapes `s` for a label value (escape_quote) or a HELP text, fixing invalid UTF-8.
std::string Escape(std::string_view s, bool escape_quote) {
  std::string out;
  out.reserve(s.size());
  size_t i = 0;
  while (i < s.size()) {
    const size_t length = Utf8SequenceLength(s, i);
    if (length == 0) {
      out += "\xEF\xBF\xBD";  // U+FFFD
      ++i;
      continue;
    }
    const char c = s[i];
    if (c == '\\') {
      out += "\\\\";
    } else if (c == '\n') {
      out += "\\n";
    } else if (c == '"' && escape_quote) {
      out += "\\\"";
    } else {
      out.append(s.data() + i, length);
    }
    i += length;
  }
  return out;
}

Status ValidateLabelNames(const std::vector<std::string>& label_names, MetricType type) {
  std::set<std::string> seen;
  for (const std::string& label : label_names) {
    AR3L_RETURN_IF_ERROR(ValidateLabelName(label));
    if (type == MetricType::kHistogram && label == "le") {
      return InvalidArgumentError("label name \"le\" is reserved for histogram buckets");
    }
    if (!seen.insert(label).second) {
      return InvalidArgumentError("duplicate label name \"" + label + "\"");
    }
  }
  return Status::Ok();
}

Status ValidateBuckets(const std::vector<double>& upper_bounds) {
  if (upper_bounds.empty()) return InvalidArgumentError("histogram needs at least one bucket");
  for (size_t i = 0; i < upper_bounds.size(); ++i) {
    if (!std::isfinite(upper_bounds[i])) {
      return InvalidArgumentError("histogram bucket bound " + std::to_string(i) + " is not finite");
    }
    if (i > 0 && !(upper_bounds[i] > upper_bounds[i - 1])) {
      return InvalidArgumentError("histogram bucket bounds must be strictly increasing (at " +
                                  std::to_string(i) + ")");
    }
  }
  return Status::Ok();
}

// Every name a family's sample lines (and HELP/TYPE lines) start with.
std::vector<std::string> SeriesNames(const std::string& name, MetricType type) {
  if (type != MetricType::kHistogram) return {name};
  return {name, name + "_bucket", name + "_sum", name + "_count"};
}

void AppendSample(const std::string& name, const std::string& label_pairs, double value,
                  std::string* out) {
  out->append(name);
  if (!label_pairs.empty()) {
    out->push_back('{');
    out->append(label_pairs);
    out->push_back('}');
  }
  out->push_back(' ');
  out->append(FormatMetricValue(value));
  out->push_back('\n');
}

void AppendSamples(const std::string& name, const std::string& label_pairs, const Counter& counter,
                   std::string* out) {
  AppendSample(name, label_pairs, counter.Value(), out);
}

void AppendSamples(const std::string& name, const std::string& label_pairs, const Gauge& gauge,
                   std::string* out) {
  AppendSample(name, label_pairs, gauge.Value(), out);
}

void AppendSamples(const std::string& name, const std::string& label_pairs,
                   const Histogram& histogram, std::string* out) {
  const Histogram::Snapshot snap = histogram.Snap();
  const std::string bucket = name + "_bucket";
  const std::string prefix = label_pairs.empty() ? "le=\"" : label_pairs + ",le=\"";
  for (size_t i = 0; i < snap.cumulative_counts.size(); ++i) {
    const std::string le =
        i < snap.upper_bounds.size() ? FormatMetricValue(snap.upper_bounds[i]) : "+Inf";
    AppendSample(bucket, prefix + le + "\"", static_cast<double>(snap.cumulative_counts[i]), out);
  }
  AppendSample(name + "_sum", label_pairs, snap.sum, out);
  AppendSample(name + "_count", label_pairs, static_cast<double>(snap.count), out);
}

// A family whose samples come from a callback at scrape time.
class CallbackFamily final : public metrics_internal::FamilyBase {
 public:
  CallbackFamily(std::string name, std::string help, MetricType type,
                 std::vector<std::string> label_names, SampleCallback callback)
      : FamilyBase(std::move(name), std::move(help), type, std::move(label_names)),
        callback_(std::move(callback)) {}

  // After this returns the callback is never called again.
  void Disable() {
    MutexLock lock(&mutex_);
    callback_ = nullptr;
  }

 protected:
  void RenderSamples(std::string* out) const override {
    std::map<std::vector<std::string>, double> samples;  // sorted, first duplicate wins
    for (LabeledValue& sample : Collect()) {
      if (sample.label_values.size() != label_names().size()) continue;
      samples.emplace(std::move(sample.label_values), sample.value);
    }
    for (const auto& [label_values, value] : samples) {
      AppendSample(name(), FormatLabelPairs(label_values), value, out);
    }
  }

 private:
  std::vector<LabeledValue> Collect() const {
    MutexLock lock(&mutex_);
    if (!callback_) return {};
    try {
      return callback_();
    } catch (const std::exception& e) {
      std::fprintf(stderr, "metrics: callback of %s failed: %s\n", name().c_str(), e.what());
    } catch (...) {
      std::fprintf(stderr, "metrics: callback of %s failed\n", name().c_str());
    }
    return {};
  }

  mutable Mutex mutex_;  // serializes calls with Disable()
  SampleCallback callback_ AR3L_GUARDED_BY(mutex_);
};

}  // namespace

const char* MetricTypeName(MetricType type) {
  switch (type) {
    case MetricType::kCounter: return "counter";
    case MetricType::kGauge: return "gauge";
    case MetricType::kHistogram: return "histogram";
  }
  return "untyped";
}

// ---- values ----------------------------------------------------------------------------------

void Counter::Increment(double amount) {
  if (!(amount >= 0.0)) return;  // negative or NaN
  AtomicAdd(&value_, amount);
}

void Gauge::Add(double delta) { AtomicAdd(&value_, delta); }

Histogram::Histogram(std::vector<double> upper_bounds)
    : upper_bounds_(std::move(upper_bounds)),
      counts_(new std::atomic<uint64_t>[upper_bounds_.size() + 1]) {
  for (size_t i = 0; i <= upper_bounds_.size(); ++i) counts_[i].store(0);
}

void Histogram::Observe(double value) {
  if (std::isnan(value)) return;
  // First bound >= value: bucket `le` counts values <= le.
  const size_t index =
      std::lower_bound(upper_bounds_.begin(), upper_bounds_.end(), value) - upper_bounds_.begin();
  counts_[index].fetch_add(1, std::memory_order_relaxed);
  AtomicAdd(&sum_, value);
}

Histogram::Snapshot Histogram::Snap() const {
  Snapshot snap;
  snap.upper_bounds = upper_bounds_;
  snap.cumulative_counts.resize(upper_bounds_.size() + 1);
  uint64_t running = 0;
  for (size_t i = 0; i <= upper_bounds_.size(); ++i) {
    running += counts_[i].load(std::memory_order_relaxed);
    snap.cumulative_counts[i] = running;
  }
  snap.count = running;
  snap.sum = sum_.load(std::memory_order_relaxed);
  return snap;
}

// ---- families --------------------------------------------------------------------------------

namespace metrics_internal {

FamilyBase::FamilyBase(std::string name, std::string help, MetricType type,
                       std::vector<std::string> label_names)
    : name_(std::move(name)),
      help_(std::move(help)),
      type_(type),
      label_names_(std::move(label_names)) {}

void FamilyBase::Render(std::string* out) const {
  if (!help_.empty()) {
    out->append("# HELP ").append(name_).append(" ").append(EscapeHelp(help_)).append("\n");
  }
  out->append("# TYPE ").append(name_).append(" ").append(MetricTypeName(type_)).append("\n");
  RenderSamples(out);
}

std::string FamilyBase::FormatLabelPairs(const std::vector<std::string>& label_values) const {
  std::string pairs;
  for (size_t i = 0; i < label_names_.size() && i < label_values.size(); ++i) {
    if (i > 0) pairs.push_back(',');
    pairs.append(label_names_[i]).append("=\"").append(EscapeLabelValue(label_values[i]));
    pairs.push_back('"');
  }
  return pairs;
}

}  // namespace metrics_internal

template <typename T>
MetricFamily<T>::MetricFamily(std::string name, std::string help, MetricType type,
                              std::vector<std::string> label_names, Factory factory)
    : FamilyBase(std::move(name), std::move(help), type, std::move(label_names)),
      factory_(std::move(factory)) {}

template <typename T>
T& MetricFamily<T>::WithLabels(const std::vector<std::string>& label_values) {
  MutexLock lock(&mutex_);
  const auto found = children_.find(label_values);
  if (found != children_.end()) return *found->second.metric;
  if (label_values.size() != label_names().size()) {
    if (!arity_error_reported_) {
      std::fprintf(stderr, "metrics: %s takes %zu label values, got %zu; update dropped\n",
                   name().c_str(), label_names().size(), label_values.size());
      arity_error_reported_ = true;
    }
    if (!detached_) detached_ = factory_();
    return *detached_;
  }
  auto [it, inserted] = children_.try_emplace(label_values);
  if (inserted) it->second = Child{factory_(), FormatLabelPairs(label_values)};
  return *it->second.metric;
}

template <typename T>
void MetricFamily<T>::RenderSamples(std::string* out) const {
  std::vector<const Child*> children;  // rendered without the lock: children are never erased
  {
    MutexLock lock(&mutex_);
    children.reserve(children_.size());
    for (const auto& entry : children_) children.push_back(&entry.second);
  }
  for (const Child* child : children) {
    AppendSamples(name(), child->label_pairs, *child->metric, out);
  }
}

template class MetricFamily<Counter>;
template class MetricFamily<Gauge>;
template class MetricFamily<Histogram>;

// ---- registry --------------------------------------------------------------------------------

namespace {

template <typename T>
StatusOr<std::shared_ptr<MetricFamily<T>>> MakeFamily(const std::string& name,
                                                      const std::string& help, MetricType type,
                                                      std::vector<std::string> label_names,
                                                      typename MetricFamily<T>::Factory factory) {
  AR3L_RETURN_IF_ERROR(ValidateMetricName(name));
  AR3L_RETURN_IF_ERROR(ValidateLabelNames(label_names, type));
  const bool unlabelled = label_names.empty();
  auto family = std::make_shared<MetricFamily<T>>(name, help, type, std::move(label_names),
                                                  std::move(factory));
  if (unlabelled) family->WithLabels({});
  return family;
}

}  // namespace

Status MetricsRegistry::Register(std::shared_ptr<metrics_internal::FamilyBase> family) {
  const std::vector<std::string> series = SeriesNames(family->name(), family->type());
  MutexLock lock(&mutex_);
  for (const std::string& s : series) {
    if (series_names_.count(s) > 0) {
      return AlreadyExistsError("metric " + family->name() + ": series " + s +
                                " is already registered");
    }
  }
  series_names_.insert(series.begin(), series.end());
  families_.emplace(family->name(), std::move(family));
  return Status::Ok();
}

StatusOr<CounterFamily*> MetricsRegistry::AddCounter(const std::string& name,
                                                     const std::string& help,
                                                     std::vector<std::string> label_names) {
  auto family = MakeFamily<Counter>(name, help, MetricType::kCounter, std::move(label_names),
                                    [] { return std::make_unique<Counter>(); });
  if (!family.ok()) return family.status();
  AR3L_RETURN_IF_ERROR(Register(*family));
  return family->get();
}

StatusOr<GaugeFamily*> MetricsRegistry::AddGauge(const std::string& name, const std::string& help,
                                                 std::vector<std::string> label_names) {
  auto family = MakeFamily<Gauge>(name, help, MetricType::kGauge, std::move(label_names),
                                  [] { return std::make_unique<Gauge>(); });
  if (!family.ok()) return family.status();
  AR3L_RETURN_IF_ERROR(Register(*family));
  return family->get();
}

StatusOr<HistogramFamily*> MetricsRegistry::AddHistogram(const std::string& name,
                                                         const std::string& help,
                                                         std::vector<double> upper_bounds,
                                                         std::vector<std::string> label_names) {
  if (!upper_bounds.empty() && std::isinf(upper_bounds.back()) && upper_bounds.back() > 0) {
    upper_bounds.pop_back();
  }
  AR3L_RETURN_IF_ERROR(ValidateBuckets(upper_bounds));
  auto family =
      MakeFamily<Histogram>(name, help, MetricType::kHistogram, std::move(label_names),
                            [upper_bounds] { return std::make_unique<Histogram>(upper_bounds); });
  if (!family.ok()) return family.status();
  AR3L_RETURN_IF_ERROR(Register(*family));
  return family->get();
}

Status MetricsRegistry::AddCallbackFamily(MetricType type, const std::string& name,
                                          const std::string& help,
                                          std::vector<std::string> label_names,
                                          SampleCallback callback) {
  if (type == MetricType::kHistogram) {
    return InvalidArgumentError("metric " + name + ": callback families are counters or gauges");
  }
  if (!callback) return InvalidArgumentError("metric " + name + ": empty callback");
  AR3L_RETURN_IF_ERROR(ValidateMetricName(name));
  AR3L_RETURN_IF_ERROR(ValidateLabelNames(label_names, type));
  return Register(std::make_shared<CallbackFamily>(name, help, type, std::move(label_names),
                                                   std::move(callback)));
}

Status MetricsRegistry::AddCallbackGauge(const std::string& name, const std::string& help,
                                         std::function<double()> callback) {
  if (!callback) return InvalidArgumentError("metric " + name + ": empty callback");
  return AddCallbackFamily(MetricType::kGauge, name, help, {},
                           [callback = std::move(callback)]() -> std::vector<LabeledValue> {
                             return {LabeledValue{{}, callback()}};
                           });
}

Status MetricsRegistry::RemoveCallback(const std::string& name) {
  std::shared_ptr<CallbackFamily> family;
  {
    MutexLock lock(&mutex_);
    const auto it = families_.find(name);
    if (it != families_.end()) family = std::dynamic_pointer_cast<CallbackFamily>(it->second);
    if (!family) return NotFoundError("no callback metric named " + name);
    families_.erase(it);
    series_names_.erase(name);
  }
  family->Disable();  // waits for a scrape that is running the callback right now
  return Status::Ok();
}

std::string MetricsRegistry::RenderText() const {
  std::vector<std::shared_ptr<const metrics_internal::FamilyBase>> families;
  {
    MutexLock lock(&mutex_);
    families.reserve(families_.size());
    for (const auto& entry : families_) families.push_back(entry.second);
  }
  std::string out;
  for (const auto& family : families) family->Render(&out);
  return out;
}

// ---- helpers ---------------------------------------------------------------------------------

std::vector<double> DefaultLatencyBuckets() {
  return {0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10};
}

StatusOr<std::vector<double>> ExponentialBuckets(double start, double factor, int count) {
  if (!(start > 0.0) || !std::isfinite(start)) {
    return InvalidArgumentError("exponential buckets: start must be > 0");
  }
  if (!(factor > 1.0) || !std::isfinite(factor)) {
    return InvalidArgumentError("exponential buckets: factor must be > 1");
  }
  if (count < 1) return InvalidArgumentError("exponential buckets: count must be >= 1");
  std::vector<double> bounds;
  bounds.reserve(count);
  double bound = start;
  for (int i = 0; i < count; ++i, bound *= factor) bounds.push_back(bound);
  AR3L_RETURN_IF_ERROR(ValidateBuckets(bounds));  // overflow to +Inf
  return bounds;
}

Status ValidateMetricName(std::string_view name) {
  const auto valid_char = [](char c, bool first) {
    return IsAsciiLetter(c) || c == '_' || c == ':' || (!first && IsAsciiDigit(c));
  };
  bool ok = !name.empty();
  for (size_t i = 0; ok && i < name.size(); ++i) ok = valid_char(name[i], i == 0);
  if (!ok) {
    return InvalidArgumentError("invalid metric name \"" + EscapeLabelValue(name) +
                                "\": must match [a-zA-Z_:][a-zA-Z0-9_:]*");
  }
  return Status::Ok();
}

Status ValidateLabelName(std::string_view name) {
  const auto valid_char = [](char c, bool first) {
    return IsAsciiLetter(c) || c == '_' || (!first && IsAsciiDigit(c));
  };
  bool ok = !name.empty();
  for (size_t i = 0; ok && i < name.size(); ++i) ok = valid_char(name[i], i == 0);
  if (!ok) {
    return InvalidArgumentError("invalid label name \"" + EscapeLabelValue(name) +
                                "\": must match [a-zA-Z_][a-zA-Z0-9_]*");
  }
  if (name.substr(0, 2) == "__") {
    return InvalidArgumentError("label name \"" + std::string(name) +
                                "\" is reserved: names starting with __ are internal");
  }
  return Status::Ok();
}

std::string FormatMetricValue(double value) {
  if (std::isnan(value)) return "NaN";
  if (std::isinf(value)) return value > 0 ? "+Inf" : "-Inf";
  constexpr double kMaxExactInteger = 9007199254740992.0;  // 2^53
  if (value == std::trunc(value) && std::fabs(value) <= kMaxExactInteger) {
    return std::to_string(static_cast<int64_t>(value));
  }
  // Plain decimals where that stays short (bucket bounds read le="0.0001", not "1e-04").
  const double magnitude = std::fabs(value);
  const std::chars_format format =
      magnitude >= 1e-5 && magnitude < 1e15 ? std::chars_format::fixed : std::chars_format::general;
  char buffer[64];
  const auto result = std::to_chars(buffer, buffer + sizeof(buffer), value, format);
  return std::string(buffer, result.ptr);
}

std::string EscapeLabelValue(std::string_view value) { return Escape(value, true); }

std::string EscapeHelp(std::string_view help) { return Escape(help, false); }

}  // namespace ar3l

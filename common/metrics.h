// Prometheus metrics: counters, gauges, histograms and scrape-time callbacks, rendered in the
// text exposition format 0.0.4. There is no global registry: the server owns a MetricsRegistry
// and hands families (or the children it looked up once) to the code that updates them.
//
// Ours rather than prometheus-cpp (1.0.1): its TextSerializer orders labels by name instead of
// as declared, writes a histogram's _count and _sum before its buckets, prints 16 significant
// digits (0.30000000000000004 -> 0.3) and "Nan", and leaves HELP texts and invalid UTF-8 as they
// are; the exposition below (tests/common/metrics_test.cc) is the contract.
//
// Hot path: look a child up once with WithLabels() and keep the reference; updating it is one
// atomic operation. WithLabels() itself holds the family's mutex for one map lookup (a scrape
// holds it only to list the children, not to render them).
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <string_view>
#include <vector>

#include "common/mutex.h"
#include "common/status.h"
#include "common/thread_annotations.h"

namespace ar3l {

// The Content-Type of RenderText(), for the /metrics handler.
inline constexpr char kPrometheusTextContentType[] = "text/plain; version=0.0.4; charset=utf-8";

enum class MetricType { kCounter, kGauge, kHistogram };

// "counter" / "gauge" / "histogram".
const char* MetricTypeName(MetricType type);

// A monotonically increasing value. Negative and NaN amounts are ignored.
class Counter {
 public:
  Counter() = default;
  Counter(const Counter&) = delete;
  Counter& operator=(const Counter&) = delete;

  void Increment(double amount = 1.0);
  double Value() const { return value_.load(std::memory_order_relaxed); }

 private:
  std::atomic<double> value_{0.0};
};

// A value that goes up and down.
class Gauge {
 public:
  Gauge() = default;
  Gauge(const Gauge&) = delete;
  Gauge& operator=(const Gauge&) = delete;

  void Set(double value) { value_.store(value, std::memory_order_relaxed); }
  void Add(double delta);
  void Sub(double delta) { Add(-delta); }
  void Increment() { Add(1.0); }
  void Decrement() { Add(-1.0); }
  double Value() const { return value_.load(std::memory_order_relaxed); }

 private:
  std::atomic<double> value_{0.0};
};

// Counts observations into fixed buckets: bucket i counts values <= upper_bounds[i], and an
// implicit +Inf bucket the rest. NaN observations are ignored. Made by the registry, which has
// validated the bounds (finite, strictly increasing).
class Histogram {
 public:
  struct Snapshot {
    std::vector<double> upper_bounds;         // without the +Inf bound
    std::vector<uint64_t> cumulative_counts;  // upper_bounds.size() + 1 entries, last is +Inf
    double sum = 0.0;
    uint64_t count = 0;  // == cumulative_counts.back()
  };

  explicit Histogram(std::vector<double> upper_bounds);
  Histogram(const Histogram&) = delete;
  Histogram& operator=(const Histogram&) = delete;

  void Observe(double value);
  // Bucket counts and count are mutually consistent; sum may lag a concurrent Observe().
  Snapshot Snap() const;

 private:
  const std::vector<double> upper_bounds_;
  std::unique_ptr<std::atomic<uint64_t>[]> counts_;  // per bucket, not cumulative, +Inf last
  std::atomic<double> sum_{0.0};
};

namespace metrics_internal {

// What every family shares; the registry renders families through this interface.
class FamilyBase {
 public:
  FamilyBase(std::string name, std::string help, MetricType type,
             std::vector<std::string> label_names);
  virtual ~FamilyBase() = default;
  FamilyBase(const FamilyBase&) = delete;
  FamilyBase& operator=(const FamilyBase&) = delete;

  const std::string& name() const { return name_; }
  MetricType type() const { return type_; }
  const std::vector<std::string>& label_names() const { return label_names_; }
  // Appends "# HELP" (unless the help text is empty), "# TYPE" and every sample line.
  void Render(std::string* out) const;

 protected:
  virtual void RenderSamples(std::string* out) const = 0;
  // `name="value",...` (escaped, no braces) for label values of the right arity.
  std::string FormatLabelPairs(const std::vector<std::string>& label_values) const;

 private:
  const std::string name_;
  const std::string help_;
  const MetricType type_;
  const std::vector<std::string> label_names_;
};

}  // namespace metrics_internal

// One metric name with its label names; a child per distinct tuple of label values.
template <typename T>
class MetricFamily final : public metrics_internal::FamilyBase {
 public:
  using Factory = std::function<std::unique_ptr<T>()>;
  MetricFamily(std::string name, std::string help, MetricType type,
               std::vector<std::string> label_names, Factory factory);

  // The child for these label values, given in the order of label_names() (so
  // WithLabels({"ComputeRewards"}) for a family labelled {"rpc"}; {} for no labels). Created
  // on first use, then the same object for the registry's lifetime. A wrong number of values
  // is a programming error: it is reported once on stderr and a detached child that is never
  // rendered is returned, so the caller does not crash.
  T& WithLabels(const std::vector<std::string>& label_values);

 protected:
  void RenderSamples(std::string* out) const override;

 private:
  struct Child {
    std::unique_ptr<T> metric;
    std::string label_pairs;  // pre-rendered, see FormatLabelPairs()
  };

  const Factory factory_;
  mutable Mutex mutex_;
  // Sorted: stable output order. Never erased, so a child's address is stable.
  std::map<std::vector<std::string>, Child> children_ AR3L_GUARDED_BY(mutex_);
  std::unique_ptr<T> detached_ AR3L_GUARDED_BY(mutex_);
  bool arity_error_reported_ AR3L_GUARDED_BY(mutex_) = false;
};

using CounterFamily = MetricFamily<Counter>;
using GaugeFamily = MetricFamily<Gauge>;
using HistogramFamily = MetricFamily<Histogram>;
extern template class MetricFamily<Counter>;
extern template class MetricFamily<Gauge>;
extern template class MetricFamily<Histogram>;

// One sample of a callback family: label values in the family's label-name order.
struct LabeledValue {
  std::vector<std::string> label_values;
  double value = 0.0;
};
using SampleCallback = std::function<std::vector<LabeledValue>()>;

class MetricsRegistry {
 public:
  MetricsRegistry() = default;
  MetricsRegistry(const MetricsRegistry&) = delete;
  MetricsRegistry& operator=(const MetricsRegistry&) = delete;

  // Registration validates the names (metric: [a-zA-Z_:][a-zA-Z0-9_:]*; label:
  // [a-zA-Z_][a-zA-Z0-9_]*, not starting with "__", no duplicates, "le" not on histograms)
  // -> INVALID_ARGUMENT, and rejects a name, or a histogram's _bucket/_sum/_count series,
  // that is already exposed -> ALREADY_EXISTS. A family without labels has its one child
  // from the start, so it is rendered (as 0) before the first update.
  StatusOr<CounterFamily*> AddCounter(const std::string& name, const std::string& help,
                                      std::vector<std::string> label_names = {});
  StatusOr<GaugeFamily*> AddGauge(const std::string& name, const std::string& help,
                                  std::vector<std::string> label_names = {});
  // `upper_bounds`: finite and strictly increasing, at least one; a trailing +Inf is dropped
  // (it is always implicit).
  StatusOr<HistogramFamily*> AddHistogram(const std::string& name, const std::string& help,
                                          std::vector<double> upper_bounds,
                                          std::vector<std::string> label_names = {});

  // Families whose samples are computed at scrape time (e.g. queries pending, read from the
  // database). `type` is kCounter or kGauge. The callback runs on the scraping thread, never
  // under the registry's lock, and must be thread-safe; an exception from it yields no
  // samples. Samples of the wrong arity are dropped, duplicates keep the first, the rest are
  // sorted by label values. The callback must stay callable until RemoveCallback(name) has
  // returned (after which it is never called again) or the registry is destroyed.
  Status AddCallbackFamily(MetricType type, const std::string& name, const std::string& help,
                           std::vector<std::string> label_names, SampleCallback callback);
  // An unlabelled callback gauge.
  Status AddCallbackGauge(const std::string& name, const std::string& help,
                          std::function<double()> callback);
  // Only callback families can be removed (children of the others are handed out). NOT_FOUND
  // if `name` is not a callback family.
  Status RemoveCallback(const std::string& name);

  // Every family, sorted by name, in the text exposition format 0.0.4. Thread-safe.
  std::string RenderText() const;

 private:
  Status Register(std::shared_ptr<metrics_internal::FamilyBase> family);

  mutable Mutex mutex_;
  std::map<std::string, std::shared_ptr<metrics_internal::FamilyBase>> families_
      AR3L_GUARDED_BY(mutex_);
  // Every name a sample line may start with.
  std::set<std::string> series_names_ AR3L_GUARDED_BY(mutex_);
};

// ---- helpers, exposed for the tests and for callers that build bucket lists ------------------

// Prometheus' default buckets, in seconds: .005 .01 .025 .05 .1 .25 .5 1 2.5 5 10.
std::vector<double> DefaultLatencyBuckets();
// start, start*factor, ... (count bounds); start > 0, factor > 1, count >= 1.
StatusOr<std::vector<double>> ExponentialBuckets(double start, double factor, int count);

Status ValidateMetricName(std::string_view name);
Status ValidateLabelName(std::string_view name);
// "+Inf", "-Inf", "NaN"; integral values up to 2^53 in magnitude as plain integers ("-0" ->
// "0"); anything else as the shortest decimal that reads back to the same double, without an
// exponent for magnitudes in [1e-5, 1e15) ("0.0001", "1e-06", "1e+20").
std::string FormatMetricValue(double value);
// Backslash, double quote and newline escaped; invalid UTF-8 bytes replaced by U+FFFD.
std::string EscapeLabelValue(std::string_view value);
// Backslash and newline escaped; invalid UTF-8 bytes replaced by U+FFFD.
std::string EscapeHelp(std::string_view help);

}  // namespace ar3l

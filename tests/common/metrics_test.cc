#include "common/metrics.h"

#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

namespace ar3l {
namespace {

// ---- names -----------------------------------------------------------------------------------

TEST(MetricNamesTest, AcceptsValidNames) {
  for (const char* name : {"a", "_a", "a:b", "ar3l_requests_total", "A1_", ":x"}) {
    EXPECT_TRUE(ValidateMetricName(name).ok()) << name;
  }
  for (const char* name : {"a", "_a", "rpc", "A1_", "le"}) {
    EXPECT_TRUE(ValidateLabelName(name).ok()) << name;
  }
}

TEST(MetricNamesTest, RejectsInvalidNames) {
  for (const char* name : {"", "1abc", "a-b", "a b", "caf\xc3\xa9", "a\"b", "a{b}"}) {
    const Status status = ValidateMetricName(name);
    EXPECT_EQ(status.code(), StatusCode::kInvalidArgument) << name;
  }
  for (const char* name : {"", "1a", "a:b", "a-b", "__name__", "__x"}) {
    const Status status = ValidateLabelName(name);
    EXPECT_EQ(status.code(), StatusCode::kInvalidArgument) << name;
  }
}

TEST(MetricNamesTest, RegistrationRejectsBadNamesWithStatus) {
  MetricsRegistry registry;
  EXPECT_EQ(registry.AddCounter("bad-name", "h").status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(registry.AddGauge("g", "h", {"ok", "bad-label"}).status().code(),
            StatusCode::kInvalidArgument);
  EXPECT_EQ(registry.AddCounter("c", "h", {"rpc", "rpc"}).status().code(),
            StatusCode::kInvalidArgument);
  EXPECT_EQ(registry.AddHistogram("h", "h", {1.0}, {"le"}).status().code(),
            StatusCode::kInvalidArgument);
  EXPECT_TRUE(registry.AddCounter("counter_with_le", "h", {"le"}).ok());  // only histograms
  EXPECT_EQ(registry.AddCallbackGauge("9lives", "h", [] { return 1.0; }).code(),
            StatusCode::kInvalidArgument);
  EXPECT_EQ(registry
                .AddCallbackFamily(MetricType::kHistogram, "cb", "h", {},
                                   [] { return std::vector<LabeledValue>{}; })
                .code(),
            StatusCode::kInvalidArgument);
  EXPECT_EQ(registry.AddCallbackGauge("no_callback", "h", nullptr).code(),
            StatusCode::kInvalidArgument);
  // Nothing half-registered: only the one valid family is rendered.
  EXPECT_EQ(registry.RenderText(), "# HELP counter_with_le h\n# TYPE counter_with_le counter\n");
}

TEST(MetricNamesTest, DuplicateAndCollidingSeriesRejected) {
  MetricsRegistry registry;
  ASSERT_TRUE(registry.AddCounter("x", "h").ok());
  EXPECT_EQ(registry.AddGauge("x", "h").status().code(), StatusCode::kAlreadyExists);
  ASSERT_TRUE(registry.AddHistogram("lat", "h", {1.0}).ok());
  EXPECT_EQ(registry.AddCounter("lat_count", "h").status().code(), StatusCode::kAlreadyExists);
  EXPECT_EQ(registry.AddGauge("lat_bucket", "h").status().code(), StatusCode::kAlreadyExists);
  ASSERT_TRUE(registry.AddGauge("y_sum", "h").ok());
  EXPECT_EQ(registry.AddHistogram("y", "h", {1.0}).status().code(), StatusCode::kAlreadyExists);
  EXPECT_EQ(registry.AddCallbackGauge("x", "h", [] { return 0.0; }).code(),
            StatusCode::kAlreadyExists);
}

TEST(MetricNamesTest, InvalidBucketsRejected) {
  MetricsRegistry registry;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  for (const std::vector<double>& bounds :
       std::vector<std::vector<double>>{{}, {1, 1}, {2, 1}, {nan}, {-inf, 1}, {inf}, {1, inf, 2}}) {
    EXPECT_EQ(registry.AddHistogram("h", "h", bounds).status().code(), StatusCode::kInvalidArgument)
        << bounds.size();
  }
  EXPECT_TRUE(registry.AddHistogram("h", "h", {-1, 0, 1, inf}).ok());  // trailing +Inf dropped
}

// ---- formatting ------------------------------------------------------------------------------

TEST(FormatMetricValueTest, IntegersWithoutExponent) {
  EXPECT_EQ(FormatMetricValue(0), "0");
  EXPECT_EQ(FormatMetricValue(-0.0), "0");
  EXPECT_EQ(FormatMetricValue(3), "3");
  EXPECT_EQ(FormatMetricValue(-2), "-2");
  EXPECT_EQ(FormatMetricValue(1e6), "1000000");
  EXPECT_EQ(FormatMetricValue(1e15), "1000000000000000");
  EXPECT_EQ(FormatMetricValue(9007199254740992.0), "9007199254740992");
}

TEST(FormatMetricValueTest, SpecialValues) {
  EXPECT_EQ(FormatMetricValue(std::numeric_limits<double>::infinity()), "+Inf");
  EXPECT_EQ(FormatMetricValue(-std::numeric_limits<double>::infinity()), "-Inf");
  EXPECT_EQ(FormatMetricValue(std::numeric_limits<double>::quiet_NaN()), "NaN");
}

TEST(FormatMetricValueTest, FractionsAreShortestAndRoundTrip) {
  EXPECT_EQ(FormatMetricValue(0.1), "0.1");
  EXPECT_EQ(FormatMetricValue(2.5), "2.5");
  EXPECT_EQ(FormatMetricValue(0.005), "0.005");
  EXPECT_EQ(FormatMetricValue(-0.25), "-0.25");
  EXPECT_EQ(FormatMetricValue(0.0001), "0.0001");
  EXPECT_EQ(FormatMetricValue(0.00001), "0.00001");
  EXPECT_EQ(FormatMetricValue(0.000001), "1e-06");
  EXPECT_EQ(FormatMetricValue(0.30000000000000004), "0.30000000000000004");
  EXPECT_EQ(FormatMetricValue(123456789012.5), "123456789012.5");
  EXPECT_EQ(FormatMetricValue(1e20), "1e+20");  // beyond 2^53: not claimed exact
  for (const double value : {1.0 / 3.0, 2.0 / 3.0, 1e-300, 123456.789, 0.1 + 0.2, 1e15 + 0.5,
                             -9.999999999999999e14, 1.7976931348623157e308, 5e-324, 1e-5}) {
    EXPECT_EQ(std::strtod(FormatMetricValue(value).c_str(), nullptr), value) << value;
  }
}

TEST(EscapeTest, LabelValuesEscaped) {
  EXPECT_EQ(EscapeLabelValue("plain"), "plain");
  EXPECT_EQ(EscapeLabelValue("a\\b\"c\nd"), "a\\\\b\\\"c\\nd");
  EXPECT_EQ(EscapeLabelValue("tab\tok"), "tab\tok");
  EXPECT_EQ(EscapeLabelValue("caf\xc3\xa9 \xe2\x82\xac \xf0\x9f\x98\x80"),
            "caf\xc3\xa9 \xe2\x82\xac \xf0\x9f\x98\x80");  // valid UTF-8 kept
}

TEST(EscapeTest, InvalidUtf8Replaced) {
  const std::string replacement = "\xEF\xBF\xBD";
  EXPECT_EQ(EscapeLabelValue("a\xff"
                             "b"),
            "a" + replacement + "b");
  EXPECT_EQ(EscapeLabelValue("\xc3"), replacement);                    // truncated
  EXPECT_EQ(EscapeLabelValue("\xc0\xaf"), replacement + replacement);  // overlong
  EXPECT_EQ(EscapeLabelValue("\xed\xa0\x80"), replacement + replacement + replacement);
}

TEST(EscapeTest, HelpEscapesBackslashAndNewlineOnly) {
  EXPECT_EQ(EscapeHelp("a \"quoted\" \\ path\nline"), "a \"quoted\" \\\\ path\\nline");
}

TEST(EscapeTest, RenderedLabelValuesAndHelpEscaped) {
  MetricsRegistry registry;
  auto family = registry.AddCounter("c", "Help with \\ and\nnewline.", {"goal"});
  ASSERT_TRUE(family.ok());
  (*family)->WithLabels({"say \"hi\"\\\n"}).Increment();
  EXPECT_EQ(registry.RenderText(),
            "# HELP c Help with \\\\ and\\nnewline.\n"
            "# TYPE c counter\n"
            "c{goal=\"say \\\"hi\\\"\\\\\\n\"} 1\n");
}

// ---- rendering -------------------------------------------------------------------------------

TEST(RenderTextTest, SmallRegistryExactText) {
  MetricsRegistry registry;
  auto requests =
      registry.AddCounter("ar3l_requests_total", "Requests by RPC and code.", {"rpc", "code"});
  auto version = registry.AddGauge("ar3l_model_version", "Newest model version.");
  auto latency =
      registry.AddHistogram("ar3l_latency_seconds", "Request latency.", {0.25, 0.5, 1.0});
  ASSERT_TRUE(requests.ok() && version.ok() && latency.ok());
  ASSERT_TRUE(
      registry.AddCallbackGauge("ar3l_queries_pending", "Pending queries.", [] { return 3.0; })
          .ok());
  ASSERT_TRUE(
      registry
          .AddCallbackFamily(MetricType::kGauge, "ar3l_queries", "Queries by state.", {"state"},
                             [] {
                               return std::vector<LabeledValue>{{{"pending"}, 3}, {{"leased"}, 1}};
                             })
          .ok());

  (*requests)->WithLabels({"StreamRewards", "OK"}).Increment(2);
  (*requests)->WithLabels({"ComputeRewards", "OK"}).Increment();
  (*requests)->WithLabels({"ComputeRewards", "INVALID_ARGUMENT"}).Increment(0.5);
  (*version)->WithLabels({}).Set(7);
  Histogram& histogram = (*latency)->WithLabels({});
  for (const double seconds : {0.125, 0.25, 0.75, 3.0}) histogram.Observe(seconds);

  EXPECT_EQ(registry.RenderText(),
            "# HELP ar3l_latency_seconds Request latency.\n"
            "# TYPE ar3l_latency_seconds histogram\n"
            "ar3l_latency_seconds_bucket{le=\"0.25\"} 2\n"
            "ar3l_latency_seconds_bucket{le=\"0.5\"} 2\n"
            "ar3l_latency_seconds_bucket{le=\"1\"} 3\n"
            "ar3l_latency_seconds_bucket{le=\"+Inf\"} 4\n"
            "ar3l_latency_seconds_sum 4.125\n"
            "ar3l_latency_seconds_count 4\n"
            "# HELP ar3l_model_version Newest model version.\n"
            "# TYPE ar3l_model_version gauge\n"
            "ar3l_model_version 7\n"
            "# HELP ar3l_queries Queries by state.\n"
            "# TYPE ar3l_queries gauge\n"
            "ar3l_queries{state=\"leased\"} 1\n"
            "ar3l_queries{state=\"pending\"} 3\n"
            "# HELP ar3l_queries_pending Pending queries.\n"
            "# TYPE ar3l_queries_pending gauge\n"
            "ar3l_queries_pending 3\n"
            "# HELP ar3l_requests_total Requests by RPC and code.\n"
            "# TYPE ar3l_requests_total counter\n"
            "ar3l_requests_total{rpc=\"ComputeRewards\",code=\"INVALID_ARGUMENT\"} 0.5\n"
            "ar3l_requests_total{rpc=\"ComputeRewards\",code=\"OK\"} 1\n"
            "ar3l_requests_total{rpc=\"StreamRewards\",code=\"OK\"} 2\n");
}

TEST(RenderTextTest, LabelledHistogramPutsLeLast) {
  MetricsRegistry registry;
  auto latency = registry.AddHistogram("lat", "h", {0.5}, {"rpc"});
  ASSERT_TRUE(latency.ok());
  (*latency)->WithLabels({"B"}).Observe(1);
  (*latency)->WithLabels({"A"}).Observe(0.5);
  EXPECT_EQ(registry.RenderText(),
            "# HELP lat h\n# TYPE lat histogram\n"
            "lat_bucket{rpc=\"A\",le=\"0.5\"} 1\n"
            "lat_bucket{rpc=\"A\",le=\"+Inf\"} 1\n"
            "lat_sum{rpc=\"A\"} 0.5\n"
            "lat_count{rpc=\"A\"} 1\n"
            "lat_bucket{rpc=\"B\",le=\"0.5\"} 0\n"
            "lat_bucket{rpc=\"B\",le=\"+Inf\"} 1\n"
            "lat_sum{rpc=\"B\"} 1\n"
            "lat_count{rpc=\"B\"} 1\n");
}

TEST(RenderTextTest, EmptyHelpOmitsTheHelpLine) {
  MetricsRegistry registry;
  ASSERT_TRUE(registry.AddGauge("g", "").ok());
  EXPECT_EQ(registry.RenderText(), "# TYPE g gauge\ng 0\n");
}

TEST(RenderTextTest, UnlabelledFamiliesRenderZeroBeforeFirstUpdate) {
  MetricsRegistry registry;
  ASSERT_TRUE(registry.AddCounter("frames_total", "Frames.").ok());
  ASSERT_TRUE(registry.AddCounter("errors_total", "Errors.", {"rpc"}).ok());
  EXPECT_EQ(registry.RenderText(),
            "# HELP errors_total Errors.\n# TYPE errors_total counter\n"
            "# HELP frames_total Frames.\n# TYPE frames_total counter\n"
            "frames_total 0\n");
}

TEST(HistogramTest, BucketsAreCumulativeAndBoundsInclusive) {
  Histogram histogram({1, 2, 4});
  for (const double value : {0.0, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, -7.0}) histogram.Observe(value);
  histogram.Observe(std::numeric_limits<double>::quiet_NaN());  // ignored
  const Histogram::Snapshot snap = histogram.Snap();
  EXPECT_EQ(snap.cumulative_counts, (std::vector<uint64_t>{3, 5, 7, 8}));
  EXPECT_EQ(snap.count, 8u);
  EXPECT_DOUBLE_EQ(snap.sum, 9.5);
}

TEST(HistogramTest, BucketHelpers) {
  EXPECT_EQ(DefaultLatencyBuckets(),
            (std::vector<double>{0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10}));
  auto exponential = ExponentialBuckets(0.001, 2, 4);
  ASSERT_TRUE(exponential.ok());
  EXPECT_EQ(*exponential, (std::vector<double>{0.001, 0.002, 0.004, 0.008}));
  EXPECT_FALSE(ExponentialBuckets(0, 2, 4).ok());
  EXPECT_FALSE(ExponentialBuckets(1, 1, 4).ok());
  EXPECT_FALSE(ExponentialBuckets(1, 2, 0).ok());
  EXPECT_FALSE(ExponentialBuckets(1e300, 1e10, 3).ok());  // overflows to +Inf
}

TEST(CounterTest, IgnoresNegativeAndNan) {
  Counter counter;
  counter.Increment();
  counter.Increment(2.5);
  counter.Increment(-1);
  counter.Increment(std::numeric_limits<double>::quiet_NaN());
  EXPECT_EQ(counter.Value(), 3.5);
}

TEST(GaugeTest, SetAddSub) {
  Gauge gauge;
  gauge.Set(10);
  gauge.Add(2.5);
  gauge.Sub(0.5);
  gauge.Increment();
  gauge.Decrement();
  gauge.Decrement();
  EXPECT_EQ(gauge.Value(), 11);
}

// ---- families --------------------------------------------------------------------------------

TEST(MetricFamilyTest, WithLabelsReturnsTheSameChild) {
  MetricsRegistry registry;
  auto family = registry.AddCounter("c", "h", {"rpc"});
  ASSERT_TRUE(family.ok());
  Counter* first = &(*family)->WithLabels({"ComputeRewards"});
  (*family)->WithLabels({"StreamRewards"});
  for (int i = 0; i < 100; ++i) (*family)->WithLabels({"x" + std::to_string(i)});
  EXPECT_EQ(&(*family)->WithLabels({"ComputeRewards"}), first);
}

TEST(MetricFamilyTest, WrongArityGetsADetachedChild) {
  MetricsRegistry registry;
  auto family = registry.AddCounter("c", "h", {"rpc"});
  ASSERT_TRUE(family.ok());
  (*family)->WithLabels({}).Increment();
  (*family)->WithLabels({"a", "b"}).Increment();
  EXPECT_EQ(registry.RenderText(), "# HELP c h\n# TYPE c counter\n");
}

TEST(CallbackFamilyTest, DropsWrongArityKeepsFirstDuplicateAndSorts) {
  MetricsRegistry registry;
  ASSERT_TRUE(registry
                  .AddCallbackFamily(MetricType::kCounter, "labels_total", "h",
                                     {"session", "source"},
                                     [] {
                                       return std::vector<LabeledValue>{
                                           {{"s2", "vlm"}, 5}, {{"s1", "vlm"}, 2},   {{"s1"}, 9},
                                           {{"s2", "vlm"}, 6}, {{"s1", "human"}, 1},
                                       };
                                     })
                  .ok());
  EXPECT_EQ(registry.RenderText(),
            "# HELP labels_total h\n# TYPE labels_total counter\n"
            "labels_total{session=\"s1\",source=\"human\"} 1\n"
            "labels_total{session=\"s1\",source=\"vlm\"} 2\n"
            "labels_total{session=\"s2\",source=\"vlm\"} 5\n");
}

TEST(CallbackFamilyTest, ThrowingCallbackYieldsNoSamples) {
  MetricsRegistry registry;
  ASSERT_TRUE(registry
                  .AddCallbackGauge("db_value", "h",
                                    []() -> double { throw std::runtime_error("db locked"); })
                  .ok());
  ASSERT_TRUE(registry.AddGauge("other", "h").ok());
  EXPECT_EQ(registry.RenderText(),
            "# HELP db_value h\n# TYPE db_value gauge\n"
            "# HELP other h\n# TYPE other gauge\nother 0\n");
}

TEST(CallbackFamilyTest, EvaluatedAtEveryScrapeUntilRemoved) {
  MetricsRegistry registry;
  std::atomic<int> calls{0};
  ASSERT_TRUE(registry.AddCallbackGauge("pending", "h", [&calls] { return ++calls; }).ok());
  EXPECT_EQ(registry.RenderText(), "# HELP pending h\n# TYPE pending gauge\npending 1\n");
  EXPECT_EQ(registry.RenderText(), "# HELP pending h\n# TYPE pending gauge\npending 2\n");
  ASSERT_TRUE(registry.RemoveCallback("pending").ok());
  EXPECT_EQ(registry.RenderText(), "");
  EXPECT_EQ(calls.load(), 2);
  EXPECT_EQ(registry.RemoveCallback("pending").code(), StatusCode::kNotFound);
  EXPECT_TRUE(registry.AddCallbackGauge("pending", "h", [] { return 0.0; }).ok());  // reusable
  ASSERT_TRUE(registry.AddCounter("plain", "h").ok());
  EXPECT_EQ(registry.RemoveCallback("plain").code(), StatusCode::kNotFound);
}

// ---- concurrency -----------------------------------------------------------------------------

TEST(MetricsConcurrencyTest, IncrementsFromThreadsSumExactly) {
  MetricsRegistry registry;
  auto counters = registry.AddCounter("c", "h", {"rpc"});
  auto gauges = registry.AddGauge("g", "h");
  auto histograms = registry.AddHistogram("lat", "h", DefaultLatencyBuckets(), {"rpc"});
  ASSERT_TRUE(counters.ok() && gauges.ok() && histograms.ok());
  constexpr int kThreads = 8;
  constexpr int kIterations = 100000;
  std::atomic<bool> done{false};
  std::thread scraper([&] {
    while (!done.load()) EXPECT_FALSE(registry.RenderText().empty());
  });
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      Counter& counter = (*counters)->WithLabels({"ComputeRewards"});  // created concurrently
      Histogram& histogram = (*histograms)->WithLabels({"ComputeRewards"});
      Gauge& gauge = (*gauges)->WithLabels({});
      for (int i = 0; i < kIterations; ++i) {
        counter.Increment();
        gauge.Add(1);
        histogram.Observe(i % 2 == 0 ? 0.0009765625 : 16.0);  // 2^-10: sums are exact
        if (i % 1000 == 0) {
          EXPECT_EQ(&(*counters)->WithLabels({"ComputeRewards"}), &counter);
          (*counters)->WithLabels({"t" + std::to_string(t)}).Increment();
        }
      }
    });
  }
  for (std::thread& thread : threads) thread.join();
  done.store(true);
  scraper.join();

  constexpr double kTotal = static_cast<double>(kThreads) * kIterations;
  EXPECT_EQ((*counters)->WithLabels({"ComputeRewards"}).Value(), kTotal);
  EXPECT_EQ((*gauges)->WithLabels({}).Value(), kTotal);
  const Histogram::Snapshot snap = (*histograms)->WithLabels({"ComputeRewards"}).Snap();
  EXPECT_EQ(snap.count, static_cast<uint64_t>(kTotal));
  EXPECT_EQ(snap.cumulative_counts.front(), static_cast<uint64_t>(kTotal / 2));
  EXPECT_EQ(snap.sum, kTotal / 2 * 0.0009765625 + kTotal / 2 * 16.0);
  for (int t = 0; t < kThreads; ++t) {
    EXPECT_EQ((*counters)->WithLabels({"t" + std::to_string(t)}).Value(), kIterations / 1000);
  }
}

TEST(MetricsConcurrencyTest, RegistrationWhileScraping) {
  MetricsRegistry registry;
  std::atomic<bool> done{false};
  std::thread scraper([&] {
    while (!done.load()) registry.RenderText();
  });
  for (int i = 0; i < 200; ++i) {
    const std::string name = "m" + std::to_string(i);
    ASSERT_TRUE(registry.AddCallbackGauge(name, "h", [] { return 1.0; }).ok());
    if (i % 2 == 0) {
      ASSERT_TRUE(registry.RemoveCallback(name).ok());
    }
  }
  done.store(true);
  scraper.join();
  const std::string text = registry.RenderText();
  EXPECT_EQ(text.find("\nm0 "), std::string::npos);
  EXPECT_NE(text.find("\nm199 1\n"), std::string::npos);
}

}  // namespace
}  // namespace ar3l

#include "tests/labeler/fake_vlm.h"

#include <thread>

namespace ar3l::testing {
namespace {

ServerProcessOptions FakeOptions(std::vector<std::string> extra_args) {
  ServerProcessOptions options;
  options.binary = "/usr/bin/python3";
  options.leading_args = {AR3L_FAKE_VLM_SCRIPT, "--port", "0"};
  options.standard_flags = false;
  options.extra_args = std::move(extra_args);
  options.start_timeout = std::chrono::seconds(30);
  return options;
}

labeler::HttpClientOptions ControlHttp() {
  labeler::HttpClientOptions options;
  options.total_timeout = std::chrono::milliseconds(10'000);
  return options;
}

}  // namespace

FakeVlm::FakeVlm(std::vector<std::string> extra_args)
    : process_(FakeOptions(std::move(extra_args))), http_(ControlHttp()) {}

::testing::AssertionResult FakeVlm::Start() { return process_.Start(); }

void FakeVlm::Configure(const nlohmann::json& config) {
  labeler::HttpPost post;
  post.url = base_url() + "/_control/config";
  post.headers = {{"Content-Type", "application/json"}};
  post.body = config.dump();
  auto reply = http_.Post(post);
  ASSERT_TRUE(reply.ok()) << reply.status().ToString();
  ASSERT_EQ(reply->status, 200) << reply->body;
}

void FakeVlm::Reset() {
  total_requests();  // lets answers still being recorded land before the counters are cleared
  labeler::HttpPost post;
  post.url = base_url() + "/_control/reset";
  post.headers = {{"Content-Type", "application/json"}};
  post.body = "{}";
  auto reply = http_.Post(post);
  ASSERT_TRUE(reply.ok()) << reply.status().ToString();
  ASSERT_EQ(reply->status, 200) << reply->body;
}

nlohmann::json FakeVlm::Stats(int log) {
  auto reply = http_.Get(base_url() + "/_control/stats?log=" + std::to_string(log));
  if (!reply.ok() || reply->status != 200) {
    ADD_FAILURE() << "fake VLM stats: " << (reply.ok() ? reply->body : reply.status().ToString());
    return nlohmann::json::object();
  }
  return nlohmann::json::parse(reply->body);
}

int64_t FakeVlm::total_requests() {
  nlohmann::json stats;
  for (int i = 0; i < 100; ++i) {
    stats = Stats(0);
    if (stats.value("in_flight", 1) == 0) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  return stats.value("total", int64_t{-1});
}

nlohmann::json FakeVlm::StatsWithLog(size_t entries) {
  nlohmann::json stats;
  for (int i = 0; i < 100; ++i) {
    stats = Stats();
    if (stats.contains("log") && stats["log"].size() >= entries) return stats;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ADD_FAILURE() << "fake VLM log has fewer than " << entries << " entries: " << stats.dump();
  return stats;
}

}  // namespace ar3l::testing

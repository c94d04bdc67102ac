// The fake VLM HTTP server of tests/fake_vlm (Gemini, OpenAI and Anthropic wire formats, with
// scripted behaviours) as a process for C++ tests: started on a free loopback port, configured
// and inspected through its /_control endpoints.
#pragma once

#include <gtest/gtest.h>

#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "services/labeler/core/http_client.h"
#include "tests/client/server_process.h"

namespace ar3l::testing {

class FakeVlm {
 public:
  // `extra_args`: e.g. {"--api-key", key} or {"--dataset", dir}.
  explicit FakeVlm(std::vector<std::string> extra_args = {});

  ::testing::AssertionResult Start();
  std::string base_url() const { return "http://127.0.0.1:" + std::to_string(process_.port()); }

  // Replaces the behaviour config (see tests/fake_vlm/README.md), e.g. {{"mode", "garbage"}}
  // or a position bias under the oracle: {{"position_bias", 0.3}, {"position_bias_seed", 1}}
  // ("Image 2" for 30 % of the ordered image pairs, whatever they show). Fails the test on
  // error.
  void Configure(const nlohmann::json& config);
  // Clears counters and the request log.
  void Reset();
  // GET /_control/stats with the last `log` request log entries.
  nlohmann::json Stats(int log = 1000);
  // Stats once the request log holds at least `entries` entries (the fake logs a request just
  // after answering it, so a client can see the answer before the entry exists).
  nlohmann::json StatsWithLog(size_t entries);
  // Requests answered, once none is in flight (so the count includes every answer the client
  // has already seen).
  int64_t total_requests();

  ServerProcess& process() { return process_; }

 private:
  ServerProcess process_;
  labeler::HttpClient http_;
};

}  // namespace ar3l::testing

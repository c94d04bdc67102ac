// Command-line flags and config file of ar3l-reward-server. Flags override the file; the
// file holds "key = value" lines with the flag names (without "--"), '#' starts a comment.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "common/status.h"

namespace ar3l::reward::server {

struct ServerOptions {
  std::string listen = "127.0.0.1:50051";         // gRPC address; port 0 picks a free one
  std::string db = "./ar3l.db";                   // SQLite database file
  std::string metrics_listen = "127.0.0.1:9464";  // Prometheus /metrics; "off" disables
  std::string port_file;                          // if set, the bound gRPC port is written here
  int64_t max_message_bytes = 64 << 20;           // per gRPC message, both directions
  int compute_threads = 0;                  // threads of the shared compute pool; 0 = every core
  uint64_t max_pixels = 4096ull * 4096ull;  // per decoded frame (decompression bombs)
  uint32_t max_side = 16384;                // per frame side
  std::string tls_cert, tls_key;            // PEM files; both set = TLS
  std::string tls_client_ca;                // PEM file; set = clients must present a cert
  std::string auth_token_file;              // bearer token file (first line)
  std::string auth_token_env = "AR3L_AUTH_TOKEN";  // or this environment variable
  int shutdown_grace_seconds = 10;                 // in-flight RPCs get this long on SIGTERM
  uint64_t max_relabel_frames = 1ull << 24;        // observations per RelabelRewards call
  uint64_t training_frame_cache_mib = 64;          // per session: labelled frames kept decoded
  // Server reflection "on" | "off"; behind the bearer token when one is set.
  std::string reflection = "on";
  // The web inspector (docs/inspector.md): "off", or HOST:PORT / PORT (loopback).
  std::string ui_listen = "off";
  std::string ui_assets_dir;      // serve the page's files from here (developing it)
  uint64_t ui_trace_steps = 200;  // per env, the recent rewards kept for the reward trace
  uint64_t ui_trace_mib = 32;     // per session, the reward trace's frames at most
  // Sessions' inference precision when their config leaves it empty: "fp32" | "bf16".
  std::string inference_precision = "fp32";

  // argv minus argv[0]; --config FILE is read first wherever it appears.
  static StatusOr<ServerOptions> Parse(const std::vector<std::string>& args);
  static std::string Usage();
};

}  // namespace ar3l::reward::server

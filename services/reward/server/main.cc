// ar3l-reward-server: opens the database, restores every session, serves the RewardService
// with health and reflection over gRPC and Prometheus metrics over HTTP, and on SIGTERM or
// SIGINT stops accepting, drains in-flight calls and checkpoints every session.
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <signal.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <optional>
#include <sstream>
#include <thread>

#include "common/log.h"
#include "common/metrics.h"
#include "services/reward/engine/session_manager.h"
#include "services/reward/inspector/inspector_server.h"
#include "services/reward/server/reward_service.h"
#include "services/reward/server/server_options.h"
#include "services/server_support/grpc_support.h"
#include "services/server_support/http_server.h"
#include "services/server_support/mapped_file_fault.h"

namespace ar3l::reward::server {
namespace {

constexpr char kComponent[] = "reward-server";

void Log(const char* level, const std::string& event, const std::string& fields = "") {
  LogEvent(kComponent, level, event, fields);
}

std::string Quoted(const std::string& s) { return JsonQuoted(s); }

// After the grace period, how long stopped work (a Train) gets to answer before it is cut off;
// its checkpoint is written either way, since shutdown waits for every handler to return.
constexpr auto kStopWorkWait = std::chrono::seconds(3);

int Run(const ServerOptions& options) {
  // SIGTERM/SIGINT are taken by a waiting thread, never by an arbitrary one mid-call.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);

  // Model compute: one pool of --compute-threads threads (default: every core) shared by all
  // sessions, each encoder pass and training update spread over it member by member;
  // LibTorch's own OpenMP pool stays at one thread (see services/reward/compute_pool.h).
  const int cores = std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
  ConfigureComputeThreads(1);
  // As many background threads (SCHED_IDLE) for RelabelRewards' passes: a relabel uses the
  // cores the live traffic leaves idle and gives them back at once.
  const int compute_threads = options.compute_threads > 0 ? options.compute_threads : cores;
  ComputePool compute_pool(compute_threads, /*background_threads=*/compute_threads);
  auto token = ReadBearerToken(options.auth_token_file, options.auth_token_env);
  auto credentials =
      ServerCredentialsFromFiles(options.tls_cert, options.tls_key, options.tls_client_ca);
  if (!token.ok() || !credentials.ok()) {
    Log("error", "bad_options",
        "\"error\":" + Quoted((!token.ok() ? token.status() : credentials.status()).ToString()));
    return 2;
  }
  storage::DatabaseOptions db_options;
  db_options.lock_owner = "ar3l-reward-server";
  auto db = storage::Database::Open(options.db, db_options);
  if (!db.ok()) {
    Log("error", "database", "\"error\":" + Quoted(db.status().ToString()));
    return 1;
  }
  EngineLimits limits;
  limits.decode.max_pixels = options.max_pixels;
  limits.decode.max_side = options.max_side;
  limits.compute_pool = &compute_pool;
  limits.training_frame_cache_bytes = options.training_frame_cache_mib << 20;
  std::optional<std::pair<std::string, uint16_t>> ui_address;
  if (options.ui_listen != "off") {
    auto parsed = inspector::ParseListenAddress(options.ui_listen);
    if (!parsed.ok()) {
      Log("error", "bad_options", "\"error\":" + Quoted(parsed.status().ToString()));
      return 2;
    }
    ui_address = *parsed;
    // The reward trace costs a frame copy per step: only with the inspector that shows it.
    limits.reward_trace.steps_per_env = options.ui_trace_steps;
    limits.reward_trace.max_bytes = options.ui_trace_mib << 20;
  }
  auto manager = SessionManager::Open(db->get(), limits, nullptr);
  if (!manager.ok()) {
    Log("error", "restore", "\"error\":" + Quoted(manager.status().ToString()));
    return 1;
  }
  // Sessions that could not be restored are served as errors (DATA_LOSS naming the reason);
  // the log says which and why, so an operator can repair or delete them.
  const auto unavailable = (*manager)->Unavailable();
  for (const auto& [id, reason] : unavailable) {
    Log("error", "session_unavailable",
        "\"session\":" + Quoted(id) + ",\"error\":" + Quoted(reason.ToString()));
  }
  Log("info", "restored",
      "\"sessions\":" + std::to_string((*manager)->List().size()) + ",\"unavailable\":" +
          std::to_string(unavailable.size()) + ",\"db\":" + Quoted(options.db));

  MetricsRegistry metrics;
  ServiceOptions service_options;
  service_options.auth_token = *token;
  service_options.max_relabel_frames = options.max_relabel_frames;
  service_options.default_precision = *ParseInferencePrecision(options.inference_precision);
  if (!InferencePrecisionSupported(service_options.default_precision)) {
    Log("error", "start",
        "\"error\":" + Quoted("--inference-precision " + options.inference_precision +
                              ": not available on this CPU (needs AVX-512 BF16)"));
    return 1;
  }
  RewardServiceImpl service(manager->get(), &metrics, service_options);

  grpc::EnableDefaultHealthCheckService(true);
  const bool reflection = options.reflection == "on";
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int port = 0;
  builder.AddListeningPort(options.listen, *credentials, &port);
  builder.SetMaxReceiveMessageSize(static_cast<int>(options.max_message_bytes));
  builder.SetMaxSendMessageSize(static_cast<int>(options.max_message_bytes));
  builder.RegisterService(&service);
  // HTTP/2 flow control: with gRPC's default 64 KiB starting window, clients pipelining
  // 340 KB requests (4 streams x 16 raw frames, 2 in flight each) stalled on window updates
  // for whole seconds: 3 of 5 benchmark runs had a phase at 2,100-2,900 frames/s instead of
  // ~5,500, none of 5 with this. The cost: a client may have up to 8 MiB per stream in
  // flight beyond what the server has read (StreamRewards reads 4 requests ahead).
  builder.AddChannelArgument(GRPC_ARG_HTTP2_STREAM_LOOKAHEAD_BYTES, 8 << 20);
  // Linking grpc++_reflection registers its plugin for every server; "off" takes it out again.
  if (!reflection) builder.SetOption(WithoutServerReflection());
  std::vector<std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>> guards;
  guards.push_back(ReflectionTokenGuard(*token));
  builder.experimental().SetInterceptorCreators(std::move(guards));
  std::unique_ptr<grpc::Server> server =
      StartGrpcServer(kComponent, &builder, options.listen, &port, "ar3l.v1.RewardService");
  if (!server) return 1;

  std::atomic<bool> serving{true};
  std::unique_ptr<HttpServer> http;
  // /healthz turns 503 once shutdown starts, so a load balancer stops sending traffic.
  if (int exit_code = StartMetricsEndpoint(
          kComponent, options.metrics_listen, &metrics, [&serving] { return serving.load(); },
          &http)) {
    return exit_code;
  }
  inspector::InspectorApi inspector_api(manager->get(), *token);
  std::unique_ptr<inspector::InspectorServer> ui;
  if (ui_address) {
    inspector::InspectorServerOptions ui_options;
    ui_options.address = ui_address->first;
    ui_options.port = ui_address->second;
    ui_options.tls_cert = options.tls_cert;
    ui_options.tls_key = options.tls_key;
    ui_options.tls_client_ca = options.tls_client_ca;
    ui_options.assets_dir = options.ui_assets_dir;
    ui = std::make_unique<inspector::InspectorServer>(ui_options, &inspector_api);
    if (Status started = ui->Start(); !started.ok()) {
      Log("error", "ui_listen", "\"error\":" + Quoted(started.ToString()));
      return 1;
    }
  }
  if (int exit_code = WritePortFileOrLog(kComponent, options.port_file, port)) return exit_code;
  Log("info", "serving",
      "\"grpc_port\":" + std::to_string(port) +
          ",\"metrics_port\":" + std::to_string(http ? http->port() : 0) +
          ",\"ui_port\":" + std::to_string(ui ? ui->port() : 0) +
          ",\"tls\":" + (options.tls_cert.empty() ? "false" : "true") +
          ",\"auth\":" + (token->empty() ? "false" : "true") +
          ",\"reflection\":" + (reflection ? "true" : "false"));

  int signal_number = 0;
  sigwait(&signals, &signal_number);
  serving.store(false);
  Log("info", "shutdown", "\"signal\":" + std::to_string(signal_number));
  server->GetHealthCheckService()->SetServingStatus(false);  // every service, for probes
  // Drain: new work is refused, work in progress finishes (within the grace period); then
  // idle streams and connections are ended at once rather than waited for.
  service.BeginDrain();
  const auto grace_end =
      std::chrono::system_clock::now() + std::chrono::seconds(options.shutdown_grace_seconds);
  const bool drained = service.WaitUntilIdle(grace_end);
  // How long responses still being written get once gRPC shuts down: a moment (not the whole
  // grace period, which idle streams would otherwise take).
  auto answers_end =
      std::min(grace_end, std::chrono::system_clock::now() + std::chrono::seconds(1));
  if (!drained) {
    Log("warning", "shutdown_grace_expired", "");
    // A Train stops at its next update, checkpoints and answers UNAVAILABLE: wait for that
    // (an update and a checkpoint, normally well under a second) rather than cut it off.
    // Other calls still running are answered UNAVAILABLE now (EndOpenCalls below).
    service.StopWork();
    const bool stopped =
        service.WaitForStoppingCalls(std::chrono::system_clock::now() + kStopWorkWait);
    answers_end = std::chrono::system_clock::now();  // what still runs is cancelled at once
    if (stopped) answers_end += std::chrono::seconds(1);
  }
  // Open streams (and calls still running now) end UNAVAILABLE with our message, not gRPC's.
  service.EndOpenCalls(/*grace_expired=*/!drained);
  // gRPC cancels (CANCELLED) calls that reach it after Shutdown has begun, before their client
  // has read the GOAWAY: callers still arriving get the service's UNAVAILABLE first, until
  // none has come for 100 ms (at most until answers_end).
  if (drained) service.WaitUntilQuiet(std::chrono::milliseconds(100), answers_end);
  server->Shutdown(answers_end);
  server->Wait();
  if (http) http->Stop();
  if (ui) ui->Stop();
  Status checkpointed = (*manager)->Shutdown();
  Log(checkpointed.ok() ? "info" : "error", "stopped",
      checkpointed.ok() ? "" : "\"error\":" + Quoted(checkpointed.ToString()));
  return checkpointed.ok() ? 0 : 1;
}

}  // namespace
}  // namespace ar3l::reward::server

int main(int argc, char** argv) {
  std::vector<std::string> args(argv + 1, argv + argc);
  for (const auto& arg : args) {
    if (arg == "--help" || arg == "-h") {
      std::fputs(ar3l::reward::server::ServerOptions::Usage().c_str(), stdout);
      return 0;
    }
  }
  ar3l::ExitCleanlyOnMappedFileFault("reward-server");
  auto options = ar3l::reward::server::ServerOptions::Parse(args);
  if (!options.ok()) {
    std::fprintf(stderr, "%s\n\n%s", options.status().ToString().c_str(),
                 ar3l::reward::server::ServerOptions::Usage().c_str());
    return 2;
  }
  return ar3l::reward::server::Run(*options);
}

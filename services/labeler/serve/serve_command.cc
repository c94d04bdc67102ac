// `ar3l-labeler serve`: the pull loop over reward servers plus the LabelerService gRPC API,
// health, and Prometheus metrics. SIGTERM/SIGINT: stop leasing, give back the queries in
// flight, stop serving.
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <signal.h>

#include <atomic>
#include <cstdio>
#include <thread>

#include "common/log.h"
#include "common/metrics.h"
#include "services/labeler/commands.h"
#include "services/labeler/core/cli_options.h"
#include "services/labeler/serve/labeler_service.h"
#include "services/labeler/serve/pull_loop.h"
#include "services/server_support/grpc_support.h"
#include "services/server_support/http_server.h"
#include "storage/database.h"

namespace ar3l::labeler {
namespace {

constexpr char kComponent[] = "labeler";

void Log(const char* level, const std::string& event, const std::string& fields = "") {
  LogEvent(kComponent, level, event, fields);
}

struct ServeOptions {
  CommonOptions common;
  PullOptions pull;
  std::string reward_auth_token_file;
  std::string reward_auth_token_env = "AR3L_AUTH_TOKEN";
  std::string reward_ca_file;
  std::string listen = "127.0.0.1:50061";
  std::string metrics_listen = "off";
  std::string port_file;
  std::string auth_token_file;
  std::string auth_token_env = "AR3L_LABELER_AUTH_TOKEN";
  std::string tls_cert, tls_key, tls_client_ca;
};

constexpr char kServeHelp[] = R"(usage: ar3l-labeler serve [flags]
Pulls queries from reward servers, labels them, returns the labels; serves LabelerService.
  --reward-server ADDRESS        reward server to pull from (repeat for several; none = only
                                 the LabelerService API)
  --session ID                   lease only this session's queries (default: any)
  --in-flight N                  pairs labelled at once (default 8)
  --lease-ms MS                  lease duration (default 300000)
  --lease-wait-ms MS             long-poll of an empty lease (default 2000)
  --labeler-id NAME              recorded with leases (default ar3l-labeler@<pid>)
  --label-backend KIND           backend that labels pulled queries (default: the first)
  --reward-auth-token-file PATH  bearer token for the reward servers (else $AR3L_AUTH_TOKEN)
  --reward-ca-file PEM           TLS to the reward servers, trusting this CA
  --listen HOST:PORT             LabelerService address (default 127.0.0.1:50061; off = none)
  --port-file PATH               write the bound port here
  --metrics-listen HOST:PORT     Prometheus /metrics and /healthz (default off)
  --auth-token-file PATH         bearer token required by LabelerService (else
                                 $AR3L_LABELER_AUTH_TOKEN; unset = none)
  --tls-cert/--tls-key PEM       serve TLS; --tls-client-ca PEM requires client certificates
)";

StatusOr<ServeOptions> ParseServeOptions(const std::vector<std::string>& args) {
  ServeOptions options;
  options.pull.labeler_id = "ar3l-labeler@" + std::to_string(getpid());
  FlagSet set(LabelerWording(" (see ar3l-labeler serve --help)"));
  CommonFlags common(&set);
  PullOptions& pull = options.pull;
  set.Add("reward-server", [&pull](const std::string& address) {
    pull.reward_servers.push_back(address);
    return Status::Ok();
  });
  set.Add("session", TextFlag(&pull.session_id));
  set.Add("in-flight", IntFlag("in-flight", 1, 1024,
                               [&pull](int64_t v) { pull.in_flight = static_cast<int>(v); }));
  set.Add("lease-ms", IntFlag("lease-ms", 1, 604'800'000,
                              [&pull](int64_t v) { pull.lease_ms = static_cast<uint32_t>(v); }));
  set.Add("lease-wait-ms", IntFlag("lease-wait-ms", 0, 30'000, [&pull](int64_t v) {
            pull.max_wait_ms = static_cast<uint32_t>(v);
          }));
  set.Add("labeler-id", TextFlag(&pull.labeler_id));
  set.Add("label-backend", TextFlag(&pull.backend));
  set.Add("reward-auth-token-file", TextFlag(&options.reward_auth_token_file));
  set.Add("reward-ca-file", TextFlag(&options.reward_ca_file));
  set.Add("listen", TextFlag(&options.listen));
  set.Add("port-file", TextFlag(&options.port_file));
  set.Add("metrics-listen", TextFlag(&options.metrics_listen));
  set.Add("auth-token-file", TextFlag(&options.auth_token_file));
  set.Add("tls-cert", TextFlag(&options.tls_cert));
  set.Add("tls-key", TextFlag(&options.tls_key));
  set.Add("tls-client-ca", TextFlag(&options.tls_client_ca));
  AR3L_RETURN_IF_ERROR(set.Parse(args));
  StatusOr<CommonOptions> shared = common.Finish();
  if (!shared.ok()) return shared.status();
  options.common = std::move(*shared);
  if (options.listen == "off" && options.pull.reward_servers.empty()) {
    return InvalidArgumentError("nothing to do: no --reward-server and --listen off");
  }
  StatusOr<std::string> token =
      ReadBearerToken(options.reward_auth_token_file, options.reward_auth_token_env);
  if (!token.ok())
    return InvalidArgumentError("--reward-auth-token-file: " + token.status().message());
  options.pull.client.bearer_token = *token;
  if (!options.reward_ca_file.empty()) {
    StatusOr<std::string> ca = ReadFileToString(options.reward_ca_file);
    if (!ca.ok()) return InvalidArgumentError("--reward-ca-file: " + ca.status().message());
    client::TlsOptions tls;
    tls.root_ca_pem = *ca;
    options.pull.client.tls = tls;
  }
  // A lease long-poll must not trip the client's own deadline.
  options.pull.client.default_deadline = std::chrono::milliseconds(30'000);
  return options;
}

int Serve(ServeOptions options) {
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);

  std::unique_ptr<storage::Database> db;
  if (options.common.db != "off") {
    storage::DatabaseOptions db_options;
    db_options.lock_owner = "ar3l-labeler serve";
    auto opened = storage::Database::Open(options.common.db, db_options);
    if (!opened.ok()) {
      Log("error", "database", "\"error\":" + JsonQuoted(opened.status().ToString()));
      return 1;
    }
    db = std::move(*opened);
  }
  auto labeler = Labeler::Create(options.common.labeler, options.common.backends, db.get());
  if (!labeler.ok()) {
    Log("error", "bad_options", "\"error\":" + JsonQuoted(labeler.status().ToString()));
    return 2;
  }
  MetricsRegistry metrics;
  RegisterLabelerMetrics(labeler->get(), &metrics);

  auto token = ReadBearerToken(options.auth_token_file, options.auth_token_env);
  auto credentials =
      ServerCredentialsFromFiles(options.tls_cert, options.tls_key, options.tls_client_ca);
  if (!token.ok() || !credentials.ok()) {
    Log("error", "bad_options",
        "\"error\":" +
            JsonQuoted((!token.ok() ? token.status() : credentials.status()).ToString()));
    return 2;
  }
  LabelerServiceImpl service(labeler->get(), &metrics, *token);
  std::unique_ptr<grpc::Server> server;
  int port = 0;
  if (options.listen != "off") {
    grpc::EnableDefaultHealthCheckService(true);
    grpc::ServerBuilder builder;
    builder.AddListeningPort(options.listen, *credentials, &port);
    builder.SetMaxReceiveMessageSize(64 << 20);
    builder.RegisterService(&service);
    server = StartGrpcServer(kComponent, &builder, options.listen, &port, "ar3l.v1.LabelerService");
    if (!server) return 1;
  }
  std::atomic<bool> serving{true};
  std::unique_ptr<HttpServer> http;
  // /healthz turns 503 once shutdown starts, so a load balancer stops sending traffic.
  if (int exit_code = StartMetricsEndpoint(
          kComponent, options.metrics_listen, &metrics, [&serving] { return serving.load(); },
          &http)) {
    return exit_code;
  }
  std::unique_ptr<PullLoop> pull;
  if (!options.pull.reward_servers.empty()) {
    auto created = PullLoop::Create(labeler->get(), options.pull);
    if (!created.ok()) {
      Log("error", "bad_options", "\"error\":" + JsonQuoted(created.status().ToString()));
      return 2;
    }
    pull = std::move(*created);
    pull->Start();
  }
  if (int exit_code = WritePortFileOrLog(kComponent, options.port_file, port)) return exit_code;
  std::string backends;
  for (const BackendConfig& b : options.common.backends) {
    if (!backends.empty()) backends += ",";
    backends += JsonQuoted(b.kind + (b.model.empty() ? "" : ":" + b.model) + ":" +
                           PromptStyleName(b.prompt_style));
  }
  Log("info", "serving",
      "\"grpc_port\":" + std::to_string(port) +
          ",\"metrics_port\":" + std::to_string(http ? http->port() : 0) + ",\"backends\":[" +
          backends + "],\"reward_servers\":" + std::to_string(options.pull.reward_servers.size()) +
          ",\"in_flight\":" + std::to_string(options.pull.in_flight));

  int signal_number = 0;
  sigwait(&signals, &signal_number);
  serving.store(false);
  Log("info", "shutdown", "\"signal\":" + std::to_string(signal_number));
  if (server) server->GetHealthCheckService()->SetServingStatus(false);
  if (pull) pull->Stop();  // gives the in-flight queries back
  if (server) {
    server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(2));
    server->Wait();
  }
  if (http) http->Stop();
  v1::LabelerStats stats;
  StatsToProto(**labeler, &stats);
  Log("info", "stopped",
      "\"queries_leased\":" + std::to_string(stats.queries_leased()) +
          ",\"labels_accepted\":" + std::to_string(stats.labels_accepted()) +
          ",\"queries_failed\":" + std::to_string(stats.queries_failed()));
  return 0;
}

}  // namespace

int RunServe(const std::vector<std::string>& args) {
  for (const std::string& arg : args) {
    if (arg == "--help" || arg == "-h") {
      std::printf("%s\n%s", kServeHelp, CommonOptionsHelp().c_str());
      return 0;
    }
  }
  StatusOr<ServeOptions> options = ParseServeOptions(args);
  if (!options.ok()) {
    std::fprintf(stderr, "ar3l-labeler serve: %s\n", options.status().message().c_str());
    return 2;
  }
  return Serve(std::move(*options));
}

}  // namespace ar3l::labeler

#include "services/reward/server/server_options.h"

#include <stdexcept>

#include "common/flags.h"

namespace ar3l::reward::server {
namespace {

using flags::FlagSet;

template <typename T>
FlagSet::Setter Number(T* field) {
  return [field](const std::string& v) -> Status {
    try {
      size_t used = 0;
      const long long parsed = std::stoll(v, &used);
      if (used != v.size() || parsed < 0) throw std::invalid_argument(v);
      *field = static_cast<T>(parsed);
      return Status::Ok();
    } catch (const std::exception&) {
      return InvalidArgumentError("'" + v + "' is not a non-negative integer");
    }
  };
}

FlagSet::Setter Text(std::string* field) {
  return [field](const std::string& v) {
    *field = v;
    return Status::Ok();
  };
}

flags::Wording ServerWording() {
  flags::Wording wording;
  wording.config_key = "key";
  wording.unexpected_argument = [](const std::string& arg) {
    return "unexpected argument '" + arg + "'";
  };
  wording.missing_value = [](const std::string& name) { return "--" + name + ": missing value"; };
  auto where = [](const flags::Flag& flag) {
    return flag.where.empty() ? "--" + flag.name : flag.where;
  };
  wording.unknown_flag = [where](const flags::Flag& flag) {
    return where(flag) + ": unknown option '" + flag.name + "'";
  };
  wording.bad_value = [where](const flags::Flag& flag, const std::string& message) {
    return where(flag) + ": " + flag.name + ": " + message;
  };
  return wording;
}

}  // namespace

StatusOr<ServerOptions> ServerOptions::Parse(const std::vector<std::string>& args) {
  ServerOptions o;
  FlagSet set(ServerWording());
  set.Add("listen", Text(&o.listen));
  set.Add("db", Text(&o.db));
  set.Add("metrics-listen", Text(&o.metrics_listen));
  set.Add("port-file", Text(&o.port_file));
  set.Add("max-message-bytes", Number(&o.max_message_bytes));
  set.Add("compute-threads", Number(&o.compute_threads));
  set.Add("max-pixels", Number(&o.max_pixels));
  set.Add("max-side", Number(&o.max_side));
  set.Add("tls-cert", Text(&o.tls_cert));
  set.Add("tls-key", Text(&o.tls_key));
  set.Add("tls-client-ca", Text(&o.tls_client_ca));
  set.Add("auth-token-file", Text(&o.auth_token_file));
  set.Add("auth-token-env", Text(&o.auth_token_env));
  set.Add("shutdown-grace-seconds", Number(&o.shutdown_grace_seconds));
  set.Add("max-relabel-frames", Number(&o.max_relabel_frames));
  set.Add("training-frame-cache-mib", Number(&o.training_frame_cache_mib));
  set.Add("reflection", Text(&o.reflection));
  set.Add("ui-listen", Text(&o.ui_listen));
  set.Add("ui-assets-dir", Text(&o.ui_assets_dir));
  set.Add("ui-trace-steps", Number(&o.ui_trace_steps));
  set.Add("ui-trace-mib", Number(&o.ui_trace_mib));
  set.Add("inference-precision", Text(&o.inference_precision));
  // The config files first, then the flags, which override them.
  AR3L_RETURN_IF_ERROR(set.Parse(args));
  if (o.tls_cert.empty() != o.tls_key.empty()) {
    return InvalidArgumentError("--tls-cert and --tls-key go together");
  }
  if (!o.tls_client_ca.empty() && o.tls_cert.empty()) {
    return InvalidArgumentError("--tls-client-ca needs --tls-cert and --tls-key");
  }
  if (o.max_message_bytes < (1 << 16) || o.max_message_bytes > (1ll << 31) - 1) {
    return InvalidArgumentError("--max-message-bytes: must be in 65536..2147483647");
  }
  if (o.max_relabel_frames < 1) {
    return InvalidArgumentError("--max-relabel-frames: must be at least 1");
  }
  if (o.training_frame_cache_mib > (uint64_t{1} << 20)) {
    return InvalidArgumentError("--training-frame-cache-mib: must be at most 1048576");
  }
  if (o.reflection != "on" && o.reflection != "off") {
    return InvalidArgumentError("--reflection: expected on or off");
  }
  if (o.ui_trace_steps > 100000) {
    return InvalidArgumentError("--ui-trace-steps: must be at most 100000");
  }
  if (o.ui_trace_mib < 1 || o.ui_trace_mib > 65536) {
    return InvalidArgumentError("--ui-trace-mib: must be in 1..65536");
  }
  if (o.inference_precision != "fp32" && o.inference_precision != "bf16") {
    return InvalidArgumentError("--inference-precision: expected fp32 or bf16");
  }
  return o;
}
std::string ServerOptions::Usage() {
  return R"(ar3l-reward-server: the AR3L reward service (gRPC).

  --config FILE                 key = value lines with the option names below
  --listen HOST:PORT            gRPC address (default 127.0.0.1:50051; port 0 = any free)
  --db PATH                     SQLite database (default ./ar3l.db)
  --metrics-listen HOST:PORT    Prometheus /metrics and /healthz (default 127.0.0.1:9464; off)
  --port-file PATH              write the bound gRPC port here once serving
  --max-message-bytes N         per message (default 67108864)
  --compute-threads N           model compute threads, shared by all sessions (default: cores)
  --max-pixels N                per decoded frame (default 16777216)
  --max-side N                  per frame side (default 16384)
  --max-relabel-frames N        observations per RelabelRewards call (default 16777216)
  --training-frame-cache-mib N  per session, labelled frames training keeps decoded; the
                                rest are read from the database when drawn (default 64)
  --tls-cert PEM --tls-key PEM  serve TLS
  --tls-client-ca PEM           require client certificates signed by this CA (mutual TLS)
  --auth-token-file PATH        require "authorization: Bearer <token>" on every RPC but health
  --auth-token-env NAME         or take the token from this variable (default AR3L_AUTH_TOKEN)
  --shutdown-grace-seconds N    on SIGTERM/SIGINT, in-flight RPCs get this long (default 10)
  --reflection on|off           gRPC server reflection (default on; behind the bearer token
                                when one is set)
  --ui-listen HOST:PORT|PORT    the web inspector, /ui/ and /api/v1/ (default off; PORT alone
                                binds 127.0.0.1); TLS and the bearer token as for gRPC
  --ui-trace-steps N            per env, recent rewards and frames kept for the inspector's
                                reward trace (default 200; 0 = none)
  --ui-trace-mib N              per session, memory of the reward trace's frames (default 32)
  --ui-assets-dir DIR           serve the inspector's page from DIR instead of the built-in
  --inference-precision P       fp32|bf16: sessions' inference encoders when their config does
                                not say (default fp32; bf16 needs AVX-512 BF16)
)";
}

}  // namespace ar3l::reward::server

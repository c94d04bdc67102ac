#include "services/reward/server/server_options.h"

#include <fstream>
#include <functional>
#include <map>
#include <sstream>

namespace ar3l::reward::server {
namespace {

using Setter = std::function<Status(ServerOptions&, const std::string&)>;

template <typename T>
Setter Number(T ServerOptions::*field) {
  return [field](ServerOptions& o, const std::string& v) -> Status {
    try {
      size_t used = 0;
      const long long parsed = std::stoll(v, &used);
      if (used != v.size() || parsed < 0) throw std::invalid_argument(v);
      o.*field = static_cast<T>(parsed);
      return Status::Ok();
    } catch (const std::exception&) {
      return InvalidArgumentError("'" + v + "' is not a non-negative integer");
    }
  };
}

Setter Text(std::string ServerOptions::*field) {
  return [field](ServerOptions& o, const std::string& v) {
    o.*field = v;
    return Status::Ok();
  };
}

const std::map<std::string, Setter>& Setters() {
  static const std::map<std::string, Setter> setters = {
      {"listen", Text(&ServerOptions::listen)},
      {"db", Text(&ServerOptions::db)},
      {"metrics-listen", Text(&ServerOptions::metrics_listen)},
      {"port-file", Text(&ServerOptions::port_file)},
      {"max-message-bytes", Number(&ServerOptions::max_message_bytes)},
      {"compute-threads", Number(&ServerOptions::compute_threads)},
      {"max-pixels", Number(&ServerOptions::max_pixels)},
      {"max-side", Number(&ServerOptions::max_side)},
      {"tls-cert", Text(&ServerOptions::tls_cert)},
      {"tls-key", Text(&ServerOptions::tls_key)},
      {"tls-client-ca", Text(&ServerOptions::tls_client_ca)},
      {"auth-token-file", Text(&ServerOptions::auth_token_file)},
      {"auth-token-env", Text(&ServerOptions::auth_token_env)},
      {"shutdown-grace-seconds", Number(&ServerOptions::shutdown_grace_seconds)},
      {"max-relabel-frames", Number(&ServerOptions::max_relabel_frames)},
      {"training-frame-cache-mib", Number(&ServerOptions::training_frame_cache_mib)},
      {"reflection", Text(&ServerOptions::reflection)},
  };
  return setters;
}

Status Apply(ServerOptions& options, const std::string& key, const std::string& value,
             const std::string& where) {
  auto it = Setters().find(key);
  if (it == Setters().end()) return InvalidArgumentError(where + ": unknown option '" + key + "'");
  Status status = it->second(options, value);
  if (!status.ok()) return InvalidArgumentError(where + ": " + key + ": " + status.message());
  return Status::Ok();
}

std::string Trim(const std::string& s) {
  const size_t begin = s.find_first_not_of(" \t\r");
  if (begin == std::string::npos) return "";
  return s.substr(begin, s.find_last_not_of(" \t\r") - begin + 1);
}

Status ReadConfigFile(ServerOptions& options, const std::string& path) {
  std::ifstream in(path);
  if (!in) return InvalidArgumentError("--config: cannot read " + path);
  std::string line;
  for (int number = 1; std::getline(in, line); ++number) {
    line = Trim(line.substr(0, line.find('#')));
    if (line.empty()) continue;
    const size_t eq = line.find('=');
    const std::string where = path + ":" + std::to_string(number);
    if (eq == std::string::npos) return InvalidArgumentError(where + ": expected key = value");
    AR3L_RETURN_IF_ERROR(
        Apply(options, Trim(line.substr(0, eq)), Trim(line.substr(eq + 1)), where));
  }
  return Status::Ok();
}

}  // namespace

StatusOr<ServerOptions> ServerOptions::Parse(const std::vector<std::string>& args) {
  ServerOptions options;
  // Pass 1: the config file; pass 2: flags, which override it.
  for (size_t i = 0; i < args.size(); ++i) {
    if (args[i] == "--config" && i + 1 < args.size()) {
      AR3L_RETURN_IF_ERROR(ReadConfigFile(options, args[i + 1]));
    } else if (args[i].rfind("--config=", 0) == 0) {
      AR3L_RETURN_IF_ERROR(ReadConfigFile(options, args[i].substr(9)));
    }
  }
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& arg = args[i];
    if (arg.rfind("--", 0) != 0) return InvalidArgumentError("unexpected argument '" + arg + "'");
    std::string key = arg.substr(2), value;
    const size_t eq = key.find('=');
    if (eq != std::string::npos) {
      value = key.substr(eq + 1);
      key = key.substr(0, eq);
    } else {
      if (i + 1 >= args.size()) return InvalidArgumentError("--" + key + ": missing value");
      value = args[++i];
    }
    if (key == "config") continue;
    AR3L_RETURN_IF_ERROR(Apply(options, key, value, "--" + key));
  }
  if (options.tls_cert.empty() != options.tls_key.empty()) {
    return InvalidArgumentError("--tls-cert and --tls-key go together");
  }
  if (!options.tls_client_ca.empty() && options.tls_cert.empty()) {
    return InvalidArgumentError("--tls-client-ca needs --tls-cert and --tls-key");
  }
  if (options.max_message_bytes < (1 << 16) || options.max_message_bytes > (1ll << 31) - 1) {
    return InvalidArgumentError("--max-message-bytes: must be in 65536..2147483647");
  }
  if (options.max_relabel_frames < 1) {
    return InvalidArgumentError("--max-relabel-frames: must be at least 1");
  }
  if (options.training_frame_cache_mib > (uint64_t{1} << 20)) {
    return InvalidArgumentError("--training-frame-cache-mib: must be at most 1048576");
  }
  if (options.reflection != "on" && options.reflection != "off") {
    return InvalidArgumentError("--reflection: expected on or off");
  }
  return options;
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
)";
}

}  // namespace ar3l::reward::server

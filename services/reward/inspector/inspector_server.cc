#include "services/reward/inspector/inspector_server.h"

#include <httplib.h>

#include <fstream>
#include <sstream>
#include <thread>
#include <utility>

#include "services/reward/inspector/embedded_assets.h"

namespace ar3l::reward::inspector {
namespace {

// The page loads only its own files and talks only to this server; images come as blobs
// (fetched with the bearer token). No inline scripts, so an injected <script> would not run
// even if a goal's text were ever put into the page as HTML.
constexpr char kContentSecurityPolicy[] =
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; "
    "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

void SecurityHeaders(httplib::Response& res) {
  res.set_header("Content-Security-Policy", kContentSecurityPolicy);
  res.set_header("X-Content-Type-Options", "nosniff");
  res.set_header("Referrer-Policy", "no-referrer");
  res.set_header("Cache-Control", "no-store");
}

}  // namespace

const char* AssetContentType(std::string_view name) {
  auto ends = [&](std::string_view ext) {
    return name.size() >= ext.size() && name.substr(name.size() - ext.size()) == ext;
  };
  if (ends(".html")) return "text/html; charset=utf-8";
  if (ends(".js")) return "text/javascript; charset=utf-8";
  if (ends(".css")) return "text/css; charset=utf-8";
  if (ends(".png")) return "image/png";
  return "application/octet-stream";
}

class InspectorServer::Impl {
 public:
  Impl(InspectorServerOptions options, const InspectorApi* api)
      : options_(std::move(options)), api_(api) {}

  Status Start(uint16_t* port) {
    if (!options_.tls_cert.empty()) {
      auto tls = std::make_unique<httplib::SSLServer>(
          options_.tls_cert.c_str(), options_.tls_key.c_str(),
          options_.tls_client_ca.empty() ? nullptr : options_.tls_client_ca.c_str());
      if (!tls->is_valid()) {
        return InvalidArgumentError("inspector: the TLS certificate or key (" + options_.tls_cert +
                                    ", " + options_.tls_key + ") does not load");
      }
      server_ = std::move(tls);
    } else {
      server_ = std::make_unique<httplib::Server>();
    }
    httplib::Server& s = *server_;
    const int threads = std::max(1, options_.threads);
    s.new_task_queue = [threads] { return new httplib::ThreadPool(threads); };
    s.set_read_timeout(5, 0);
    s.set_write_timeout(5, 0);
    s.set_idle_interval(0, 100000);
    s.set_keep_alive_max_count(1000);
    s.set_keep_alive_timeout(5);
    s.set_payload_max_length(options_.max_body_bytes);
    s.Get("/", [](const httplib::Request&, httplib::Response& res) { res.set_redirect("/ui/"); });
    s.Get(R"(/ui/([A-Za-z0-9_.-]*))", [this](const httplib::Request& req, httplib::Response& res) {
      ServeAsset(req.matches[1].str(), res);
    });
    auto api = [this](const httplib::Request& req, httplib::Response& res) { ServeApi(req, res); };
    s.Get(R"(/api/.*)", api);
    s.Post(R"(/api/.*)", api);
    s.Put(R"(/api/.*)", api);
    s.Delete(R"(/api/.*)", api);
    s.Patch(R"(/api/.*)", api);
    s.set_error_handler([](const httplib::Request&, httplib::Response& res) {
      if (!res.body.empty()) return;
      SecurityHeaders(res);
      res.set_content("{\"error\":{\"code\":" + std::to_string(res.status) + ",\"message\":\"" +
                          "HTTP " + std::to_string(res.status) + "\"}}",
                      "application/json");
    });
    const int bound = options_.port == 0
                          ? s.bind_to_any_port(options_.address)
                          : (s.bind_to_port(options_.address, options_.port) ? options_.port : -1);
    if (bound <= 0) {
      return UnavailableError("inspector: cannot listen on " + options_.address + ":" +
                              std::to_string(options_.port));
    }
    *port = static_cast<uint16_t>(bound);
    thread_ = std::thread([this] { server_->listen_after_bind(); });
    return Status::Ok();
  }

  void Stop() {
    if (server_) server_->stop();
    if (thread_.joinable()) thread_.join();
  }

 private:
  void ServeAsset(std::string name, httplib::Response& res) {
    if (name.empty()) name = "index.html";
    SecurityHeaders(res);
    if (!options_.assets_dir.empty()) {
      std::ifstream in(options_.assets_dir + "/" + name, std::ios::binary);
      if (in && name.find("..") == std::string::npos) {
        std::ostringstream bytes;
        bytes << in.rdbuf();
        res.set_content(bytes.str(), AssetContentType(name));
        return;
      }
    } else if (const EmbeddedAsset* asset = FindEmbeddedAsset(name)) {
      res.set_content(std::string(asset->bytes), AssetContentType(name));
      return;
    }
    res.status = 404;
    res.set_content("{\"error\":{\"code\":404,\"message\":\"no such file\"}}", "application/json");
  }

  void ServeApi(const httplib::Request& req, httplib::Response& res) {
    ApiRequest request;
    request.method = req.method;
    request.path = req.path;
    for (const auto& [name, value] : req.params) request.params.emplace(name, value);
    request.body = req.body;
    request.authorization = req.get_header_value("Authorization");
    ApiReply reply = api_->Handle(request);
    SecurityHeaders(res);
    res.status = reply.status;
    if (reply.status == 401) res.set_header("WWW-Authenticate", "Bearer");
    res.set_content(std::move(reply.body), reply.content_type);
  }

  const InspectorServerOptions options_;
  const InspectorApi* const api_;
  std::unique_ptr<httplib::Server> server_;
  std::thread thread_;
};

InspectorServer::InspectorServer(InspectorServerOptions options, const InspectorApi* api)
    : impl_(std::make_unique<Impl>(std::move(options), api)) {}

InspectorServer::~InspectorServer() { Stop(); }

Status InspectorServer::Start() { return impl_->Start(&port_); }

void InspectorServer::Stop() { impl_->Stop(); }

StatusOr<std::pair<std::string, uint16_t>> ParseListenAddress(const std::string& text) {
  std::string host = "127.0.0.1";
  std::string port_text = text;
  if (!text.empty() && text.front() == '[') {
    const size_t close = text.find(']');
    if (close == std::string::npos || close + 1 >= text.size() || text[close + 1] != ':') {
      return InvalidArgumentError("--ui-listen: '" + text + "' is not [IPv6]:PORT");
    }
    host = text.substr(1, close - 1);
    port_text = text.substr(close + 2);
  } else if (const size_t colon = text.rfind(':'); colon != std::string::npos) {
    host = text.substr(0, colon);
    port_text = text.substr(colon + 1);
  }
  if (host.empty() || port_text.empty() || port_text.size() > 5 ||
      port_text.find_first_not_of("0123456789") != std::string::npos ||
      std::stoi(port_text) > 65535) {
    return InvalidArgumentError("--ui-listen: '" + text + "' is not HOST:PORT or PORT (0-65535)");
  }
  return std::make_pair(host, static_cast<uint16_t>(std::stoi(port_text)));
}

}  // namespace ar3l::reward::inspector

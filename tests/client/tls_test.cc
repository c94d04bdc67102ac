// TLS and mutual TLS between the C++ client and the real server, with certificates made by
// the openssl command line tool for this test (skipped when it is missing).
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <optional>
#include <sstream>
#include <string>

#include "clients/cpp/reward_client.h"
#include "tests/client/server_process.h"

namespace ar3l::testing {
namespace {

using client::ClientOptions;
using client::RewardClient;
using client::TlsOptions;

std::string ReadText(const std::string& path) {
  std::ifstream in(path);
  std::ostringstream out;
  out << in.rdbuf();
  return out.str();
}

// A CA, a server certificate for 127.0.0.1 / localhost and a client certificate, all signed
// by the CA, in a temp directory.
class Certificates {
 public:
  Certificates() {
    dir_ = std::filesystem::temp_directory_path() /
           ("ar3l-tls-" + std::to_string(::testing::UnitTest::GetInstance()->random_seed()) + "-" +
            std::to_string(reinterpret_cast<uintptr_t>(this)));
    std::filesystem::create_directories(dir_);
    ok_ = Run("openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes "
              "-keyout ca.key -out ca.pem -days 2 -subj /CN=ar3l-test-ca") &&
          Issue("server", "subjectAltName=IP:127.0.0.1,DNS:localhost") &&
          Issue("client", "extendedKeyUsage=clientAuth");
  }
  ~Certificates() {
    std::error_code ignored;
    std::filesystem::remove_all(dir_, ignored);
  }

  bool ok() const { return ok_; }
  std::string Path(const std::string& name) const { return (dir_ / name).string(); }
  std::string Pem(const std::string& name) const { return ReadText(Path(name)); }

 private:
  bool Run(const std::string& command) const {
    const std::string line = "cd '" + dir_.string() + "' && " + command + " >>openssl.log 2>&1";
    return std::system(line.c_str()) == 0;
  }
  bool Issue(const std::string& name, const std::string& extension) const {
    std::ofstream(Path(name + ".ext")) << extension << "\n";
    return Run("openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout " +
               name + ".key -out " + name + ".csr -subj /CN=" + name) &&
           Run("openssl x509 -req -in " + name +
               ".csr -CA ca.pem -CAkey ca.key -CAcreateserial "
               "-days 2 -out " +
               name + ".pem -extfile " + name + ".ext");
  }

  std::filesystem::path dir_;
  bool ok_ = false;
};

class TlsTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    if (std::system("openssl version >/dev/null 2>&1") == 0) certificates_ = new Certificates();
  }
  static void TearDownTestSuite() {
    delete certificates_;
    certificates_ = nullptr;
  }
  void SetUp() override {
    if (certificates_ == nullptr) GTEST_SKIP() << "no openssl command";
    ASSERT_TRUE(certificates_->ok()) << ReadText(certificates_->Path("openssl.log"));
  }

  static ServerProcessOptions ServerOptions(bool mutual) {
    ServerProcessOptions options;
    options.extra_args = {"--tls-cert", certificates_->Path("server.pem"), "--tls-key",
                          certificates_->Path("server.key")};
    if (mutual) {
      options.extra_args.insert(options.extra_args.end(),
                                {"--tls-client-ca", certificates_->Path("ca.pem")});
    }
    return options;
  }

  static RewardClient Connect(const ServerProcess& server, std::optional<TlsOptions> tls) {
    ClientOptions options;
    options.tls = std::move(tls);
    options.default_deadline = std::chrono::milliseconds(5000);
    auto client = RewardClient::Connect(server.address(), options);
    EXPECT_TRUE(client.ok()) << client.error().ToString();
    return std::move(*client);
  }

  static TlsOptions ServerAuthOnly() {
    TlsOptions tls;
    tls.root_ca_pem = certificates_->Pem("ca.pem");
    return tls;
  }

  static Certificates* certificates_;
};

Certificates* TlsTest::certificates_ = nullptr;

TEST_F(TlsTest, TlsClientReachesATlsServerAndPlaintextDoesNot) {
  ServerProcess server(ServerOptions(false));
  ASSERT_TRUE(server.Start());

  auto listed = Connect(server, ServerAuthOnly()).ListSessions();
  EXPECT_TRUE(listed.ok()) << listed.error().ToString();

  auto plaintext = Connect(server, std::nullopt).ListSessions();
  ASSERT_FALSE(plaintext.ok());
  EXPECT_EQ(plaintext.error().code, grpc::StatusCode::UNAVAILABLE);

  TlsOptions untrusted;  // system roots do not know the test CA
  untrusted.root_ca_pem = certificates_->Pem("client.pem");
  EXPECT_EQ(Connect(server, untrusted).ListSessions().error().code, grpc::StatusCode::UNAVAILABLE);

  TlsOptions renamed = ServerAuthOnly();  // the certificate names 127.0.0.1 and localhost only
  renamed.server_name_override = "elsewhere.example";
  EXPECT_EQ(Connect(server, renamed).ListSessions().error().code, grpc::StatusCode::UNAVAILABLE);
  EXPECT_EQ(server.Stop(), 0) << server.ReadLog();
}

TEST_F(TlsTest, MutualTlsNeedsTheClientCertificate) {
  ServerProcess server(ServerOptions(true));
  ASSERT_TRUE(server.Start());

  auto anonymous = Connect(server, ServerAuthOnly()).ListSessions();
  ASSERT_FALSE(anonymous.ok());
  EXPECT_EQ(anonymous.error().code, grpc::StatusCode::UNAVAILABLE);

  TlsOptions mutual = ServerAuthOnly();
  mutual.client_cert_pem = certificates_->Pem("client.pem");
  mutual.client_key_pem = certificates_->Pem("client.key");
  {
    RewardClient client = Connect(server, mutual);
    auto health = client.HealthCheck();
    ASSERT_TRUE(health.ok()) << health.error().ToString();
    EXPECT_EQ(*health, grpc::health::v1::HealthCheckResponse::SERVING);
    auto listed = client.ListSessions();
    EXPECT_TRUE(listed.ok()) << listed.error().ToString();
  }
  EXPECT_EQ(server.Stop(), 0) << server.ReadLog();
}

}  // namespace
}  // namespace ar3l::testing

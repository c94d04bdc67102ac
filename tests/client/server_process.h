// Runs the real ar3l-reward-server binary for integration tests: on a free loopback port
// (`--listen 127.0.0.1:0 --port-file`), with a database in a fresh temp directory, its log in
// that directory; stopped with SIGTERM (SIGKILL when it does not exit in time).
//
//   ar3l::testing::ServerProcess server;
//   ASSERT_TRUE(server.Start());
//   auto client = RewardClient::Connect(server.address());
//   ...
//   EXPECT_EQ(server.Stop(), 0);  // or let the destructor stop it
//
// Or derive a test fixture from ServerTest, which starts one server per test.
#pragma once

#include <gtest/gtest.h>
#include <sys/types.h>

#include <chrono>
#include <memory>
#include <string>
#include <utility>
#include <vector>

namespace ar3l::testing {

struct ServerProcessOptions {
  // The server binary; the default is the build tree's (AR3L_REWARD_SERVER_PATH).
  std::string binary;
  // Arguments right after the binary, before the fixture's flags: e.g. {"serve"} to run
  // `ar3l-labeler serve`, which takes the same --listen/--port-file/--db/--metrics-listen.
  std::vector<std::string> leading_args;
  // false: of the fixture's flags only --port-file is passed (for other servers, e.g. the fake
  // VLM: binary /usr/bin/python3, leading_args {script, "--port", "0"}).
  bool standard_flags = true;
  // Flags appended after the fixture's own (--listen, --port-file, --db, --metrics-listen off),
  // e.g. {"--tls-cert", cert, "--tls-key", key}.
  std::vector<std::string> extra_args;
  // Environment variables set for the server. AR3L_AUTH_TOKEN is removed from the inherited
  // environment unless set here, so servers run without a token by default.
  std::vector<std::pair<std::string, std::string>> env;
  // The database file; empty = ar3l.db in the temp directory.
  std::string db_path;
  // How long Start() waits for the port file.
  std::chrono::seconds start_timeout{60};
};

class ServerProcess {
 public:
  explicit ServerProcess(ServerProcessOptions options = {});
  ~ServerProcess();  // stops the server and removes the temp directory
  ServerProcess(const ServerProcess&) = delete;
  ServerProcess& operator=(const ServerProcess&) = delete;

  // Starts the server (again, after Stop or Kill: same database, new port) and waits until it
  // serves. On failure the message includes the tail of the server's log.
  ::testing::AssertionResult Start();
  // SIGTERM, then SIGKILL after `grace`. Returns the exit code, 128 + signal when killed by a
  // signal, or -1 when it was not running.
  int Stop(std::chrono::seconds grace = std::chrono::seconds(20));
  // SIGKILL now (e.g. crash tests); returns like Stop().
  int Kill();

  bool running() const { return pid_ > 0; }
  pid_t pid() const { return pid_; }
  int port() const { return port_; }
  std::string address() const { return "127.0.0.1:" + std::to_string(port_); }
  const std::string& dir() const { return dir_; }
  const std::string& db_path() const { return db_path_; }
  std::string log_path() const { return dir_ + "/server.log"; }
  // The whole log of every run so far.
  std::string ReadLog() const;

 private:
  ::testing::AssertionResult Spawn();
  ::testing::AssertionResult WaitForPort();
  // Waits up to `timeout` for the process to exit; the exit code or -1 while it runs.
  int Reap(std::chrono::milliseconds timeout);

  ServerProcessOptions options_;
  std::string dir_;
  std::string db_path_;
  std::string port_file_;
  pid_t pid_ = -1;
  int port_ = 0;
};

// A fixture with one fresh server per test; override Options() to configure it.
class ServerTest : public ::testing::Test {
 protected:
  virtual ServerProcessOptions Options() { return {}; }
  void SetUp() override;
  // Stops the server and expects a clean exit (code 0); prints its log otherwise.
  void TearDown() override;

  ServerProcess& server() { return *server_; }

 private:
  std::unique_ptr<ServerProcess> server_;
};

}  // namespace ar3l::testing

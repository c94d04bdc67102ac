// The shared command-line and config-file parser (common/flags.h) and ar3l-reward-server's
// options over it (services/reward/server/server_options.cc): order, config files first,
// overrides, and each usage error as the server words it.
#include "common/flags.h"

#include <gtest/gtest.h>

#include <cstdio>
#include <filesystem>
#include <fstream>

#include "services/reward/server/server_options.h"

namespace ar3l {
namespace {

using reward::server::ServerOptions;

class FlagsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::temp_directory_path() /
           ("ar3l_flags_test_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::create_directories(dir_);
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }

  std::string File(const std::string& name, const std::string& text) {
    const std::string path = (dir_ / name).string();
    std::ofstream(path) << text;
    return path;
  }

  static flags::Wording Plain() {
    flags::Wording wording;
    wording.unexpected_argument = [](const std::string& arg) { return "stray " + arg; };
    wording.missing_value = [](const std::string& name) { return "bare " + name; };
    wording.unknown_flag = [](const flags::Flag& flag) {
      return "unknown " + flag.name + (flag.where.empty() ? "" : " at " + flag.where);
    };
    return wording;
  }

  std::filesystem::path dir_;
};

TEST_F(FlagsTest, ConfigLinesComeFirstThenFlagsInOrder) {
  const std::string conf = File("a.conf", "# comment\n  b = from file  # trailing\n\na=1\n");
  flags::FlagSet set(Plain());
  std::vector<std::string> seen;
  for (const char* name : {"a", "b"}) {
    set.Add(name, [&seen, name](const std::string& value) {
      seen.push_back(std::string(name) + "=" + value);
      return Status::Ok();
    });
  }
  set.AddSwitch("s", [&seen](const std::string& value) {
    seen.push_back("s=" + value);
    return Status::Ok();
  });
  ASSERT_TRUE(set.Parse({"--a", "2", "--s", "--config", conf, "--b=x=y", "--a=", "--s=no"}).ok());
  EXPECT_EQ(seen, (std::vector<std::string>{"b=from file", "a=1", "a=2", "s=true", "b=x=y",
                                            "a=", "s=no"}));
}

TEST_F(FlagsTest, UsageErrorsAreWordedByTheProgram) {
  flags::FlagSet set(Plain());
  set.Add("a", [](const std::string&) { return Status::Ok(); });
  set.Add("n", [](const std::string& v) {
    return v == "bad" ? InvalidArgumentError("no good") : Status::Ok();
  });
  EXPECT_EQ(set.Parse({"x"}).message(), "stray x");
  EXPECT_EQ(set.Parse({"--"}).message(), "stray --");
  EXPECT_EQ(set.Parse({"--a", "1", "--a"}).message(), "bare a");
  EXPECT_TRUE(set.Parse({"--a", "--n"}).ok());  // a value may start with --
  EXPECT_EQ(set.Parse({"--zz", "1"}).message(), "unknown zz");
  EXPECT_EQ(set.Parse({"--n", "bad"}).message(), "no good");
  EXPECT_EQ(set.Parse({"--config", File("u.conf", "zz = 1\n")}).message(),
            "unknown zz at " + (dir_ / "u.conf").string() + ":1");
  EXPECT_EQ(set.Parse({"--config", File("s.conf", "\nnothing\n")}).message(),
            (dir_ / "s.conf").string() + ":2: expected key = value");
  EXPECT_EQ(set.Parse({"--config", (dir_ / "none").string()}).message(),
            "--config: cannot read " + (dir_ / "none").string());
  std::vector<flags::Flag> unknown;
  EXPECT_TRUE(set.Apply({{"a", "1"}, {"zz", "2"}}, &unknown).ok());
  ASSERT_EQ(unknown.size(), 1u);
  EXPECT_EQ(unknown[0].name, "zz");
}

TEST_F(FlagsTest, ServerOptionsDefaultsConfigAndOverrides) {
  auto defaults = ServerOptions::Parse({});
  ASSERT_TRUE(defaults.ok()) << defaults.status().ToString();
  EXPECT_EQ(defaults->listen, "127.0.0.1:50051");
  EXPECT_EQ(defaults->auth_token_env, "AR3L_AUTH_TOKEN");
  EXPECT_EQ(defaults->reflection, "on");
  EXPECT_EQ(defaults->inference_precision, "fp32");
  const std::string conf =
      File("reward.conf", "listen = 0.0.0.0:1  # c\n\n db=/x.db\nmax-side = 77\n");
  auto set = ServerOptions::Parse({"--listen", "z:2", "--config", conf, "--max-side=5"});
  ASSERT_TRUE(set.ok()) << set.status().ToString();
  EXPECT_EQ(set->listen, "z:2");  // flags override the file, wherever --config is
  EXPECT_EQ(set->db, "/x.db");
  EXPECT_EQ(set->max_side, 5u);
  auto last = ServerOptions::Parse({"--listen=a:1", "--listen", "b:2"});
  ASSERT_TRUE(last.ok());
  EXPECT_EQ(last->listen, "b:2");
}

TEST_F(FlagsTest, ServerOptionsErrorsAreAsBefore) {
  auto message = [](std::vector<std::string> args) {
    auto parsed = ServerOptions::Parse(args);
    return parsed.ok() ? std::string("ok") : parsed.status().message();
  };
  EXPECT_EQ(message({"stray"}), "unexpected argument 'stray'");
  EXPECT_EQ(message({"--db"}), "--db: missing value");
  EXPECT_EQ(message({"--bogus", "1"}), "--bogus: unknown option 'bogus'");
  EXPECT_EQ(message({"--max-side", "-1"}),
            "--max-side: max-side: '-1' is not a non-negative integer");
  EXPECT_EQ(message({"--max-side", "12x"}),
            "--max-side: max-side: '12x' is not a non-negative integer");
  const std::string unknown = File("unknown.conf", "listen = a\nbogus = 1\n");
  EXPECT_EQ(message({"--config", unknown}), unknown + ":2: unknown option 'bogus'");
  const std::string nested = File("nested.conf", "config = other.conf\n");
  EXPECT_EQ(message({"--config", nested}), nested + ":1: unknown option 'config'");
  const std::string bad = File("bad.conf", "max-side = -3\n");
  EXPECT_EQ(message({"--config", bad}), bad + ":1: max-side: '-3' is not a non-negative integer");
  const std::string syntax = File("syntax.conf", "listen\n");
  EXPECT_EQ(message({"--config", syntax}), syntax + ":1: expected key = value");
  EXPECT_EQ(message({"--tls-cert", "a"}), "--tls-cert and --tls-key go together");
  EXPECT_EQ(message({"--reflection", "maybe"}), "--reflection: expected on or off");
  EXPECT_EQ(message({"--inference-precision", "fp16"}),
            "--inference-precision: expected fp32 or bf16");
  EXPECT_EQ(message({"--max-message-bytes", "100"}),
            "--max-message-bytes: must be in 65536..2147483647");
  EXPECT_NE(ServerOptions::Usage().find("--training-frame-cache-mib N"), std::string::npos);
}

}  // namespace
}  // namespace ar3l

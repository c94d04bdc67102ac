// The command lines of ar3l-reward-server and ar3l-labeler serve|batch|eval: flags are
// "--name value" or "--name=value" (split by CLI11); `--config FILE` reads "name = value"
// lines (flag names without "--", '#' starts a comment, blank lines ignored) as if they were
// given before every command-line flag, wherever it appears. Each program declares its flags
// with a setter and words its usage errors; the setters run in the order the flags come.
#pragma once

#include <functional>
#include <map>
#include <set>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "common/status.h"

namespace ar3l::flags {

struct Flag {
  Flag(std::string name, std::string value, std::string where = "")
      : name(std::move(name)), value(std::move(value)), where(std::move(where)) {}
  std::string name;   // without "--"
  std::string value;  // "true" for a switch given bare
  std::string where;  // "PATH:LINE" for a config-file line; empty on the command line
};

// How a program words its usage errors (each kept as it was before the shared parser).
struct Wording {
  // A config-file line without '=' is refused as
  //   "<config_where_prefix>PATH:LINE: expected <config_key> = value".
  std::string config_key = "key";
  std::string config_where_prefix;
  std::function<std::string(const std::string& arg)> unexpected_argument;  // not a flag
  std::function<std::string(const std::string& name)> missing_value;       // last, bare
  std::function<std::string(const Flag& flag)> unknown_flag;
  // A setter's error; null: the setter's message as it is.
  std::function<std::string(const Flag& flag, const std::string& message)> bad_value;
};

// Surrounding spaces, tabs and carriage returns removed.
std::string Trim(std::string_view text);

// The config file's lines as flags (where = "PATH:LINE"), in file order. INVALID_ARGUMENT
// "--config: cannot read PATH", or for a line without '=' the `wording`'s message.
StatusOr<std::vector<Flag>> ReadConfigFile(const std::string& path, const Wording& wording);

class FlagSet {
 public:
  // Parses the value; an INVALID_ARGUMENT's message is worded by Wording::bad_value.
  using Setter = std::function<Status(const std::string& value)>;

  explicit FlagSet(Wording wording);
  FlagSet(const FlagSet&) = delete;
  FlagSet& operator=(const FlagSet&) = delete;

  // --name VALUE; `set` is called once per value given, in order.
  void Add(const std::string& name, Setter set);
  // --name alone means "true"; --name=VALUE gives VALUE.
  void AddSwitch(const std::string& name, Setter set);

  // Splits `args` (argv after the program or command name) with CLI11: the lines of every
  // --config file (in the order of the --config flags), then the command-line flags in order,
  // then the command-line flags this set lacks (for Apply to refuse or pass on). A stray
  // argument, a bare last flag that takes a value and an unreadable config file are errors.
  StatusOr<std::vector<Flag>> Split(const std::vector<std::string>& args) const;
  // Calls the setters in order. A flag this set lacks goes to `unknown` in order, or is an
  // error when `unknown` is null.
  Status Apply(const std::vector<Flag>& flags, std::vector<Flag>* unknown = nullptr) const;
  // Split, then Apply with unknown flags as errors.
  Status Parse(const std::vector<std::string>& args) const;

 private:
  Wording wording_;
  std::map<std::string, Setter> setters_;
  std::set<std::string> switches_;
};

}  // namespace ar3l::flags

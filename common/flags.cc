#include "common/flags.h"

#include <CLI/CLI.hpp>
#include <algorithm>
#include <fstream>

namespace ar3l::flags {

std::string Trim(std::string_view text) {
  const size_t begin = text.find_first_not_of(" \t\r");
  if (begin == std::string_view::npos) return "";
  const size_t end = text.find_last_not_of(" \t\r");
  return std::string(text.substr(begin, end - begin + 1));
}

StatusOr<std::vector<Flag>> ReadConfigFile(const std::string& path, const Wording& wording) {
  std::ifstream in(path);
  if (!in) return InvalidArgumentError("--config: cannot read " + path);
  std::vector<Flag> flags;
  std::string line;
  for (int number = 1; std::getline(in, line); ++number) {
    line = Trim(line.substr(0, line.find('#')));
    if (line.empty()) continue;
    const std::string where = path + ":" + std::to_string(number);
    const size_t eq = line.find('=');
    if (eq == std::string::npos) {
      return InvalidArgumentError(wording.config_where_prefix + where + ": expected " +
                                  wording.config_key + " = value");
    }
    flags.push_back({Trim(line.substr(0, eq)), Trim(line.substr(eq + 1)), where});
  }
  return flags;
}

FlagSet::FlagSet(Wording wording) : wording_(std::move(wording)) {}

void FlagSet::Add(const std::string& name, Setter set) { setters_[name] = std::move(set); }

void FlagSet::AddSwitch(const std::string& name, Setter set) {
  Add(name, std::move(set));
  switches_.insert(name);
}

StatusOr<std::vector<Flag>> FlagSet::Split(const std::vector<std::string>& args) const {
  // CLI11 takes "--name=" as a bare --name that then eats the next argument: give it the
  // empty value as its own argument.
  std::vector<std::string> tokens;
  for (const std::string& arg : args) {
    if (arg.size() > 3 && arg.rfind("--", 0) == 0 && arg.find('=') == arg.size() - 1) {
      tokens.push_back(arg.substr(0, arg.size() - 1));
      tokens.emplace_back();
    } else {
      tokens.push_back(arg);
    }
  }
  // A flag that takes a value but comes last without one (CLI11 would say "1 required
  // missing", or take an unknown one for a stray argument).
  for (size_t i = 0; i < tokens.size(); ++i) {
    const std::string& arg = tokens[i];
    if (arg.size() <= 2 || arg.rfind("--", 0) != 0 || arg.find('=') != std::string::npos ||
        switches_.count(arg.substr(2)) > 0) {
      continue;
    }
    if (i + 1 == tokens.size()) return InvalidArgumentError(wording_.missing_value(arg.substr(2)));
    ++i;  // its value
  }

  CLI::App app;
  app.set_help_flag();  // each program answers --help itself, with its own text
  app.allow_extras();   // unknown flags and stray arguments are worded below
  std::map<const CLI::Option*, std::string> names;
  auto declare = [&](CLI::Option* option, const std::string& name) {
    option->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
    names[option] = name;
  };
  CLI::Option* config = app.add_option("--config")->expected(1)->allow_extra_args(false);
  declare(config, "config");
  for (const auto& [name, setter] : setters_) {
    if (name == "config") continue;
    declare(switches_.count(name)
                ? app.add_flag("--" + name)
                : app.add_option("--" + name)->expected(1)->allow_extra_args(false),
            name);
  }
  try {
    app.parse(std::vector<std::string>(tokens.rbegin(), tokens.rend()));
  } catch (const CLI::ParseError& error) {
    return InvalidArgumentError(error.what());
  }
  // What CLI11 did not know, in order: flags this set lacks (with the value that follows a
  // bare one) go to the end for Apply; a stray argument before any of them is an error.
  std::vector<Flag> unknown;
  const std::vector<std::string> extras = app.remaining();
  for (size_t i = 0; i < extras.size(); ++i) {
    const std::string& extra = extras[i];
    if (extra.rfind("--", 0) != 0 || extra.size() == 2) {
      if (unknown.empty()) return InvalidArgumentError(wording_.unexpected_argument(extra));
      break;
    }
    const size_t eq = extra.find('=');
    Flag flag{extra.substr(2, eq == std::string::npos ? std::string::npos : eq - 2), "", ""};
    if (eq != std::string::npos) {
      flag.value = extra.substr(eq + 1);
    } else if (i + 1 < extras.size() && extras[i + 1].rfind("--", 0) != 0) {
      flag.value = extras[++i];
    }
    unknown.push_back(std::move(flag));
  }

  std::vector<Flag> from_files, given;
  std::map<const CLI::Option*, size_t> taken;  // results used so far, per option
  for (const CLI::Option* option : app.parse_order()) {
    const std::string& value = option->results().at(taken[option]++);
    if (option != config) {
      given.push_back({names.at(option), value, ""});
      continue;
    }
    StatusOr<std::vector<Flag>> lines = ReadConfigFile(value, wording_);
    if (!lines.ok()) return lines.status();
    from_files.insert(from_files.end(), lines->begin(), lines->end());
  }
  from_files.insert(from_files.end(), given.begin(), given.end());
  from_files.insert(from_files.end(), unknown.begin(), unknown.end());
  return from_files;
}

Status FlagSet::Apply(const std::vector<Flag>& flags, std::vector<Flag>* unknown) const {
  for (const Flag& flag : flags) {
    auto it = setters_.find(flag.name);
    if (it == setters_.end()) {
      if (unknown == nullptr) return InvalidArgumentError(wording_.unknown_flag(flag));
      unknown->push_back(flag);
      continue;
    }
    Status status = it->second(flag.value);
    if (!status.ok()) {
      return wording_.bad_value ? InvalidArgumentError(wording_.bad_value(flag, status.message()))
                                : status;
    }
  }
  return Status::Ok();
}

Status FlagSet::Parse(const std::vector<std::string>& args) const {
  StatusOr<std::vector<Flag>> flags = Split(args);
  if (!flags.ok()) return flags.status();
  return Apply(*flags);
}

}  // namespace ar3l::flags

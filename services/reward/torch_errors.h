// One line for an exception out of LibTorch, for a Status that ends up in a gRPC reply or a
// log line. c10::Error's what() appends "Exception raised from ..." and a native backtrace
// ("frame #0: ...", 30+ lines); TorchScript errors add a source excerpt. Only the first line of
// the message without the backtrace names the problem.
#pragma once

#include <c10/util/Exception.h>

#include <exception>
#include <string>

namespace ar3l::reward {

inline std::string ExceptionLine(const std::exception& e) {
  const auto* c10_error = dynamic_cast<const c10::Error*>(&e);
  std::string message = c10_error != nullptr ? c10_error->what_without_backtrace() : e.what();
  message = message.substr(0, message.find_first_of("\r\n"));
  while (!message.empty() && message.back() == ' ') message.pop_back();
  constexpr size_t kMaxLength = 300;
  if (message.size() > kMaxLength) message = message.substr(0, kMaxLength) + "...";
  return message.empty() ? "unknown error" : message;
}

}  // namespace ar3l::reward

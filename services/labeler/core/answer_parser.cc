#include "services/labeler/core/answer_parser.h"

#include <cctype>
#include <set>
#include <vector>

namespace ar3l::labeler {
namespace {

std::vector<std::string> Lines(std::string_view text) {
  std::vector<std::string> lines;
  std::string current;
  for (char c : text) {
    if (c == '\n' || c == '\r') {
      lines.push_back(current);
      current.clear();
    } else {
      current += c;
    }
  }
  lines.push_back(current);
  return lines;
}

// Lower-case words and numbers of a line; Markdown and punctuation become separators.
std::vector<std::string> Tokens(const std::string& line) {
  std::vector<std::string> tokens;
  std::string current;
  auto flush = [&] {
    if (!current.empty()) tokens.push_back(current);
    current.clear();
  };
  for (size_t i = 0; i < line.size(); ++i) {
    const unsigned char c = static_cast<unsigned char>(line[i]);
    if (std::isalnum(c)) {
      // A digit glued to letters ("image2", "2nd") stays part of that word.
      current += static_cast<char>(std::tolower(c));
    } else if (c == '.' && !current.empty() &&
               std::isdigit(static_cast<unsigned char>(current[0])) && i + 1 < line.size() &&
               std::isdigit(static_cast<unsigned char>(line[i + 1]))) {
      current += '.';  // "0.5" is one number, not the verdict 0
    } else {
      flush();
    }
  }
  flush();
  return tokens;
}

bool IsAllowedDigit(const std::string& token, bool binary) {
  if (token == "0" || token == "1") return true;
  return !binary && token == "2";
}

// Words that may surround a bare verdict without changing it.
bool IsFillerWord(const std::string& token) {
  static const std::set<std::string> kFiller = {
      "answer", "final", "the",    "is",       "my", "label",  "verdict", "reply",  "output",
      "result", "image", "choice", "response", "i",  "choose", "pick",    "select", "option"};
  return kFiller.count(token) > 0;
}

struct LineVerdict {
  int verdict = -1;   // 0/1/2 (binary: 0/1); -1 none; -2 conflicting digits
  bool bare = false;  // nothing but the verdict and filler words ("Final answer: **2**")
};

LineVerdict VerdictOfLine(const std::string& line, bool binary) {
  LineVerdict result;
  const std::vector<std::string> tokens = Tokens(line);
  if (tokens.empty()) return result;
  std::set<std::string> digits;
  bool only_filler = true;
  bool yes = false, no = false;
  for (const std::string& token : tokens) {
    if (IsAllowedDigit(token, binary)) {
      digits.insert(token);
    } else if (binary && (token == "yes" || token == "no")) {
      (token == "yes" ? yes : no) = true;
    } else if (!IsFillerWord(token)) {
      only_filler = false;
    }
  }
  if (binary && digits.empty() && only_filler && yes != no) {
    result.verdict = yes ? 1 : 0;  // "Yes." / "Answer: no"
    result.bare = true;
    return result;
  }
  if (digits.empty()) return result;
  if (digits.size() > 1) {
    result.verdict = -2;
    return result;
  }
  result.verdict = std::stoi(*digits.begin());
  result.bare = only_filler && !(yes || no);
  return result;
}

}  // namespace

ParsedAnswer ParseAnswer(std::string_view text, PromptStyle style) {
  const bool binary = IsBinary(style);
  ParsedAnswer parsed;
  const std::vector<std::string> lines = Lines(text);
  std::vector<LineVerdict> verdicts;
  for (const std::string& line : lines) verdicts.push_back(VerdictOfLine(line, binary));
  // A bare verdict line wins, the last one first ("2" followed by an explanation that names
  // both images); otherwise the last line that holds digits decides.
  const LineVerdict* chosen = nullptr;
  for (auto it = verdicts.rbegin(); it != verdicts.rend() && chosen == nullptr; ++it) {
    if (it->bare && it->verdict >= 0) chosen = &*it;
  }
  for (auto it = verdicts.rbegin(); it != verdicts.rend() && chosen == nullptr; ++it) {
    if (it->verdict != -1) chosen = &*it;
  }
  if (chosen == nullptr) {
    parsed.invalid_reason = text.find_first_not_of(" \t\r\n") == std::string_view::npos
                                ? "empty answer"
                                : "unparseable answer (no verdict found)";
    return parsed;
  }
  if (chosen->verdict == -2) {
    parsed.invalid_reason = "ambiguous answer (different verdicts on its deciding line)";
    return parsed;
  }
  parsed.verdict = chosen->verdict;
  if (binary) {
    parsed.label = chosen->verdict;  // 1 = Image 2 better, 0 = not
  } else {
    parsed.label = chosen->verdict == 0 ? -1 : chosen->verdict - 1;  // 1 -> 0, 2 -> 1, 0 -> -1
  }
  return parsed;
}

}  // namespace ar3l::labeler

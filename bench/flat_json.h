// The benchmarks' output format: one flat JSON object, name -> number, that
// bench/merge_results.py merges into build/bench-results.json.
#pragma once

#include <fstream>
#include <map>
#include <string>

namespace ar3l::bench {

// Writes `figures` to `path`; an empty path writes nothing.
inline void WriteFlatJson(const std::string& path, const std::map<std::string, double>& figures) {
  if (path.empty()) return;
  std::ofstream out(path);
  out.precision(10);
  out << "{\n";
  size_t i = 0;
  for (const auto& [name, value] : figures) {
    out << "  \"" << name << "\": " << value << (++i < figures.size() ? ",\n" : "\n");
  }
  out << "}\n";
}

}  // namespace ar3l::bench

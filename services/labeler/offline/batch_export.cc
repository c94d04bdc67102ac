#include "services/labeler/offline/batch_export.h"

#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>

#include "services/labeler/offline/batch_job.h"

namespace ar3l::labeler {
namespace {

using json = nlohmann::ordered_json;
using storage::BatchItemStatus;
using storage::BatchLabelRow;

std::string Dump(const json& value) {
  return value.dump(-1, ' ', false, json::error_handler_t::replace);
}

json OptionalInt(const std::optional<int>& value) { return value ? json(*value) : json(nullptr); }

// Under the eval protocol: an item without a label counts as wrong.
std::optional<bool> Correct(const BatchLabelRow& row) {
  if (!row.truth) return std::nullopt;
  if (!row.label) return false;
  return PredictedClass(*row.label) == PredictedClass(*row.truth);
}

json RawAnswers(const BatchLabelRow& row) {
  json answers = json::parse(row.raw_answers, nullptr, false);
  return answers.is_discarded() ? json::array({row.raw_answers}) : answers;
}

json RowObject(const BatchLabelRow& row) {
  const std::optional<bool> correct = Correct(row);
  return json{{"job", row.job},
              {"key", row.item_key},
              {"task", row.task},
              {"first", row.first_ref},
              {"second", row.second_ref},
              {"truth", OptionalInt(row.truth)},
              {"status", storage::BatchItemStatusName(row.status)},
              {"label", OptionalInt(row.label)},
              {"predicted", row.label ? json(PredictedClass(*row.label)) : json(nullptr)},
              {"correct", correct ? json(*correct) : json(nullptr)},
              {"error", row.error},
              {"backend", row.backend},
              {"model", row.model},
              {"prompt_style", row.prompt_style},
              {"latency_ms", row.latency_ms},
              {"input_tokens", row.input_tokens},
              {"output_tokens", row.output_tokens},
              {"attempts", row.attempts},
              {"cached", row.cached},
              {"created_unix_ms", row.created_unix_ms},
              {"raw_answers", RawAnswers(row)}};
}

std::string CsvValue(const json& value) {
  if (value.is_null()) return "";
  if (value.is_string()) return value.get<std::string>();
  return Dump(value);
}

// Writes `produce`'s text to path.tmp, then renames it over `path`.
template <typename Produce>
Status WriteAtomically(const std::string& path, Produce produce) {
  const std::string temp = path + ".tmp";
  {
    std::ofstream out(temp, std::ios::binary | std::ios::trunc);
    if (!out) return InternalError("cannot write " + temp);
    produce(out);
    out.flush();
    if (!out) return InternalError("cannot write " + temp);
  }
  if (std::rename(temp.c_str(), path.c_str()) != 0) {
    std::remove(temp.c_str());
    return InternalError("cannot rename " + temp + " to " + path);
  }
  return Status::Ok();
}

}  // namespace

std::string RowToJson(const BatchLabelRow& row) { return Dump(RowObject(row)); }

Status WriteFileAtomically(const std::string& path, const std::string& text) {
  return WriteAtomically(path, [&text](std::ofstream& out) { out << text; });
}

std::string CsvField(const std::string& text) {
  if (text.find_first_of(",\"\r\n") == std::string::npos) return text;
  std::string quoted = "\"";
  for (char c : text) {
    if (c == '"') quoted += '"';
    quoted += c;
  }
  return quoted + "\"";
}

Status WriteJsonl(const std::vector<BatchLabelRow>& rows, const std::string& path) {
  return WriteAtomically(path, [&rows](std::ofstream& out) {
    for (const BatchLabelRow& row : rows) out << RowToJson(row) << '\n';
  });
}

Status WriteCsv(const std::vector<BatchLabelRow>& rows, const std::string& path) {
  return WriteAtomically(path, [&rows](std::ofstream& out) {
    bool first = true;
    for (const char* column : kCsvColumns) {
      out << (first ? "" : ",") << column;
      first = false;
    }
    out << "\r\n";
    for (const BatchLabelRow& row : rows) {
      const json object = RowObject(row);
      first = true;
      for (const char* column : kCsvColumns) {
        out << (first ? "" : ",") << CsvField(CsvValue(object.at(column)));
        first = false;
      }
      out << "\r\n";
    }
  });
}

}  // namespace ar3l::labeler

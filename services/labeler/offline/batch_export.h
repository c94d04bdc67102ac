// Exports of a job's stored results: JSON Lines (one object per item) and CSV (one row per
// item, RFC 4180 quoting), both in item order, truth and correctness included when known.
#pragma once

#include <string>
#include <vector>

#include "common/status.h"
#include "storage/batch_labels.h"

namespace ar3l::labeler {

// The CSV columns, in order.
inline constexpr const char* kCsvColumns[] = {
    "job",          "key",           "task",     "first",        "second",
    "truth",        "status",        "label",    "predicted",    "correct",
    "error",        "backend",       "model",    "prompt_style", "latency_ms",
    "input_tokens", "output_tokens", "attempts", "cached",       "created_unix_ms",
    "raw_answers"};

// One JSON object (no newline) for a row: the CSV columns, with raw_answers as an array,
// truth/label/predicted/correct null when unknown.
std::string RowToJson(const storage::BatchLabelRow& row);

// Write to `path` through a temporary file renamed into place, so a reader never sees half a
// file. INTERNAL naming the path when it cannot be written.
Status WriteJsonl(const std::vector<storage::BatchLabelRow>& rows, const std::string& path);
Status WriteCsv(const std::vector<storage::BatchLabelRow>& rows, const std::string& path);

// Writes `text` to `path` the same way (for reports).
Status WriteFileAtomically(const std::string& path, const std::string& text);

// `text` as one CSV field: quoted (with doubled quotes) when it holds a comma, quote or line
// break.
std::string CsvField(const std::string& text);

}  // namespace ar3l::labeler

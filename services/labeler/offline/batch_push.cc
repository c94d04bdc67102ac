#include "services/labeler/offline/batch_push.h"

#include <chrono>
#include <nlohmann/json.hpp>

#include "clients/cpp/reward_client.h"
#include "storage/database.h"

namespace ar3l::labeler {
namespace {

using storage::BatchLabelRow;

constexpr size_t kMaxRejectionsShown = 10;

int64_t NowUnixMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

// gRPC and ar3l codes share their numbers (both are the canonical codes).
Status FromClientError(const client::Error& error, const std::string& what) {
  return Status(static_cast<StatusCode>(static_cast<int>(error.code)), what + ": " + error.message);
}

v1::Image ToProtoImage(LoadedImage image) {
  v1::Image proto;
  switch (image.encoding) {
    case ImageEncoding::kPng: proto.set_encoding(v1::Image::PNG); break;
    case ImageEncoding::kJpeg: proto.set_encoding(v1::Image::JPEG); break;
    case ImageEncoding::kRawRgb8: proto.set_encoding(v1::Image::RAW_RGB8); break;
  }
  proto.set_width(image.width);
  proto.set_height(image.height);
  proto.set_data(std::move(image.bytes));
  return proto;
}

// The proto's convention for multi-turn answers: the turns joined by blank lines.
std::string JoinedAnswer(const std::string& raw_answers_json) {
  const nlohmann::json answers = nlohmann::json::parse(raw_answers_json, nullptr, false);
  if (!answers.is_array()) return raw_answers_json;
  std::string joined;
  for (const nlohmann::json& answer : answers) {
    if (!answer.is_string()) continue;
    if (!joined.empty()) joined += "\n\n";
    joined += answer.get<std::string>();
  }
  return joined;
}

StatusOr<client::PairLabel> MakePairLabel(const BatchLabelRow& row, const ImageLoader& loader,
                                          const std::string& session_id) {
  StatusOr<LoadedImage> first = loader.Load(row.first_ref);
  if (!first.ok()) return first.status();
  StatusOr<LoadedImage> second = loader.Load(row.second_ref);
  if (!second.ok()) return second.status();
  client::PairLabel label;
  label.session_id = session_id;
  label.ground_truth_first = first->ground_truth;
  label.ground_truth_second = second->ground_truth;
  label.first = ToProtoImage(std::move(*first));
  label.second = ToProtoImage(std::move(*second));
  label.label = *row.label;
  label.provenance.source_backend = row.backend;
  label.provenance.model = row.model;
  label.provenance.prompt_style = row.prompt_style;
  label.provenance.raw_answer = JoinedAnswer(row.raw_answers);
  label.provenance.latency_ms = static_cast<uint32_t>(row.latency_ms);
  label.provenance.input_tokens = static_cast<uint32_t>(row.input_tokens);
  label.provenance.output_tokens = static_cast<uint32_t>(row.output_tokens);
  return label;
}

void Reject(PushSummary& summary, const std::string& key, const std::string& reason) {
  ++summary.rejected;
  if (summary.rejections.size() < kMaxRejectionsShown)
    summary.rejections.push_back(key + ": " + reason);
}

// Collects labels into IngestLabels calls of at most chunk_items labels and chunk_bytes of
// images, and records what each call got accepted.
class ChunkedPush {
 public:
  ChunkedPush(const client::RewardClient& client, storage::Database& db, const std::string& job,
              const PushOptions& options, PushSummary& summary)
      : client_(client),
        db_(db),
        job_(job),
        destination_(PushDestination(options)),
        options_(options),
        summary_(summary) {}

  // Sends what is collected first when `label` would not fit.
  Status Add(const std::string& key, client::PairLabel label) {
    const size_t size = label.first.data().size() + label.second.data().size();
    if (!labels_.empty() &&
        (labels_.size() >= options_.chunk_items || bytes_ + size > options_.chunk_bytes)) {
      AR3L_RETURN_IF_ERROR(Flush());
    }
    keys_.push_back(key);
    labels_.push_back(std::move(label));
    bytes_ += size;
    return Status::Ok();
  }

  Status Flush() {
    if (labels_.empty()) return Status::Ok();
    client::Result<std::vector<client::LabelOutcome>> outcomes = client_.IngestLabels(labels_);
    if (!outcomes.ok()) return FromClientError(outcomes.error(), "IngestLabels");
    if (outcomes->size() != labels_.size()) {
      return InternalError("IngestLabels answered " + std::to_string(outcomes->size()) +
                           " outcomes for " + std::to_string(labels_.size()) + " labels");
    }
    std::vector<storage::BatchPush> accepted;
    for (size_t i = 0; i < labels_.size(); ++i) {
      const client::LabelOutcome& outcome = (*outcomes)[i];
      if (outcome.kind == client::LabelOutcome::Kind::kRejected) {
        Reject(summary_, keys_[i], outcome.reason);
      } else {
        accepted.push_back({keys_[i], outcome.label_id});
      }
    }
    summary_.accepted += accepted.size();
    keys_.clear();
    labels_.clear();
    bytes_ = 0;
    return db_.batch_labels().MarkPushed(job_, accepted, destination_, NowUnixMs());
  }

 private:
  const client::RewardClient& client_;
  storage::Database& db_;
  const std::string& job_;
  const std::string destination_;
  const PushOptions& options_;
  PushSummary& summary_;
  std::vector<std::string> keys_;
  std::vector<client::PairLabel> labels_;
  size_t bytes_ = 0;
};

}  // namespace

std::string PushDestination(const PushOptions& options) {
  return options.address + "/" + options.session_id;
}

StatusOr<PushSummary> PushJob(storage::Database& db, const std::string& job,
                              const ImageLoader& loader, const PushOptions& options) {
  client::ClientOptions client_options;
  client_options.bearer_token = options.auth_token;
  client::Result<client::RewardClient> client =
      client::RewardClient::Connect(options.address, client_options);
  if (!client.ok()) return FromClientError(client.error(), "--push " + options.address);
  client::Result<v1::Session> session = client->GetSession(options.session_id);
  if (!session.ok()) return FromClientError(session.error(), "session " + options.session_id);

  StatusOr<std::vector<BatchLabelRow>> rows = db.batch_labels().List(job);
  if (!rows.ok()) return rows.status();
  StatusOr<std::unordered_set<std::string>> pushed =
      db.batch_labels().PushedKeys(job, PushDestination(options));
  if (!pushed.ok()) return pushed.status();

  PushSummary summary;
  ChunkedPush push(*client, db, job, options, summary);
  for (const BatchLabelRow& row : *rows) {
    if (row.status != storage::BatchItemStatus::kLabelled) continue;
    ++summary.labelled;
    if (pushed->count(row.item_key)) {
      ++summary.already_pushed;
      continue;
    }
    StatusOr<client::PairLabel> label = MakePairLabel(row, loader, options.session_id);
    if (!label.ok()) {
      Reject(summary, row.item_key, label.status().ToString());
      continue;
    }
    AR3L_RETURN_IF_ERROR(push.Add(row.item_key, std::move(*label)));
  }
  AR3L_RETURN_IF_ERROR(push.Flush());
  return summary;
}

}  // namespace ar3l::labeler

#include "services/reward/inspector/inspector_api.h"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>

#include <cmath>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <optional>
#include <string_view>
#include <utility>
#include <vector>

#include "ar3l/v1/reward_service.pb.h"
#include "common/image.h"
#include "services/reward/server/convert.h"
#include "services/reward/server/session_to_proto.h"

namespace ar3l::reward::inspector {
namespace {

using nlohmann::json;
namespace pb = google::protobuf;

ApiReply Json(const json& value, int status = 200) {
  ApiReply reply;
  reply.status = status;
  // Non-ASCII and invalid UTF-8 (a VLM's answer may hold either) are escaped or replaced, so
  // the body is always valid JSON.
  reply.body = value.dump(-1, ' ', /*ensure_ascii=*/true, json::error_handler_t::replace);
  return reply;
}

ApiReply Error(int status, const std::string& message) {
  return Json({{"error", {{"code", status}, {"message", message}}}}, status);
}

int HttpStatusOf(const Status& status) {
  switch (status.code()) {
    case StatusCode::kInvalidArgument: return 400;
    case StatusCode::kUnauthenticated: return 401;
    case StatusCode::kPermissionDenied: return 403;
    case StatusCode::kNotFound: return 404;
    case StatusCode::kAlreadyExists:
    case StatusCode::kFailedPrecondition: return 409;
    case StatusCode::kResourceExhausted: return 429;
    case StatusCode::kUnavailable: return 503;
    default: return 500;
  }
}

ApiReply Error(const Status& status) { return Error(HttpStatusOf(status), status.message()); }

// A proto message as JSON with its fields' JSON names (lowerCamelCase), every field present,
// 64-bit integers as numbers (protobuf's own JSON printer writes them as strings, which a
// chart would have to parse), enums by name, non-finite doubles as null.
json ProtoToJson(const pb::Message& message) {
  json out = json::object();
  const pb::Descriptor* descriptor = message.GetDescriptor();
  const pb::Reflection* reflection = message.GetReflection();
  for (int i = 0; i < descriptor->field_count(); ++i) {
    const pb::FieldDescriptor* field = descriptor->field(i);
    auto scalar = [&](int index) -> json {
      const bool repeated = field->is_repeated();
      switch (field->cpp_type()) {
        case pb::FieldDescriptor::CPPTYPE_INT32:
          return repeated ? reflection->GetRepeatedInt32(message, field, index)
                          : reflection->GetInt32(message, field);
        case pb::FieldDescriptor::CPPTYPE_INT64:
          return repeated ? reflection->GetRepeatedInt64(message, field, index)
                          : reflection->GetInt64(message, field);
        case pb::FieldDescriptor::CPPTYPE_UINT32:
          return repeated ? reflection->GetRepeatedUInt32(message, field, index)
                          : reflection->GetUInt32(message, field);
        case pb::FieldDescriptor::CPPTYPE_UINT64:
          return repeated ? reflection->GetRepeatedUInt64(message, field, index)
                          : reflection->GetUInt64(message, field);
        case pb::FieldDescriptor::CPPTYPE_DOUBLE:
        case pb::FieldDescriptor::CPPTYPE_FLOAT: {
          double v = field->cpp_type() == pb::FieldDescriptor::CPPTYPE_DOUBLE
                         ? (repeated ? reflection->GetRepeatedDouble(message, field, index)
                                     : reflection->GetDouble(message, field))
                         : (repeated ? reflection->GetRepeatedFloat(message, field, index)
                                     : reflection->GetFloat(message, field));
          return std::isfinite(v) ? json(v) : json(nullptr);
        }
        case pb::FieldDescriptor::CPPTYPE_BOOL:
          return repeated ? reflection->GetRepeatedBool(message, field, index)
                          : reflection->GetBool(message, field);
        case pb::FieldDescriptor::CPPTYPE_ENUM:
          return (repeated ? reflection->GetRepeatedEnum(message, field, index)
                           : reflection->GetEnum(message, field))
              ->name();
        case pb::FieldDescriptor::CPPTYPE_STRING:
          if (field->type() == pb::FieldDescriptor::TYPE_BYTES) return nullptr;  // never sent
          return repeated ? reflection->GetRepeatedString(message, field, index)
                          : reflection->GetString(message, field);
        case pb::FieldDescriptor::CPPTYPE_MESSAGE:
          return ProtoToJson(repeated ? reflection->GetRepeatedMessage(message, field, index)
                                      : reflection->GetMessage(message, field));
      }
      return nullptr;
    };
    if (field->is_repeated()) {
      json values = json::array();
      for (int j = 0; j < reflection->FieldSize(message, field); ++j) values.push_back(scalar(j));
      out[field->json_name()] = std::move(values);
    } else if (field->cpp_type() == pb::FieldDescriptor::CPPTYPE_MESSAGE &&
               !reflection->HasField(message, field)) {
      out[field->json_name()] = nullptr;
    } else {
      out[field->json_name()] = scalar(0);
    }
  }
  return out;
}

std::vector<std::string_view> Segments(std::string_view path) {
  std::vector<std::string_view> out;
  size_t start = 0;
  while (start < path.size()) {
    size_t slash = path.find('/', start);
    if (slash == std::string_view::npos) slash = path.size();
    if (slash > start) out.push_back(path.substr(start, slash - start));
    start = slash + 1;
  }
  return out;
}

bool TokensEqual(const std::string& a, const std::string& b) {
  // Constant time in the token's length: a timing probe learns nothing of its bytes.
  unsigned char diff = a.size() == b.size() ? 0 : 1;
  for (size_t i = 0; i < a.size(); ++i) diff |= a[i] ^ (i < b.size() ? b[i] : 0);
  return diff == 0;
}

std::optional<std::string> Param(const ApiRequest& request, const std::string& name) {
  auto it = request.params.find(name);
  if (it == request.params.end()) return std::nullopt;
  return it->second;
}

// A positive decimal id ("query id 0x1" is an error, not 1).
StatusOr<int64_t> ParseId(std::string_view text, const std::string& what) {
  int64_t value = 0;
  if (text.empty() || text.size() > 18) {
    return InvalidArgumentError(what + ": '" + std::string(text.substr(0, 40)) +
                                "' is not an id (1-18 digits)");
  }
  for (char c : text) {
    if (c < '0' || c > '9') {
      return InvalidArgumentError(what + ": '" + std::string(text.substr(0, 40)) +
                                  "' is not an id (1-18 digits)");
    }
    value = value * 10 + (c - '0');
  }
  if (value < 1) return InvalidArgumentError(what + ": ids start at 1");
  return value;
}

StatusOr<int> ParseLabel(const json& value, const std::string& where) {
  if (!value.is_number_integer()) {
    return InvalidArgumentError(where +
                                ": must be 0 (first better), 1 (second better) or -1 "
                                "(equal/unsure)");
  }
  const int64_t label = value.get<int64_t>();
  if (label < -1 || label > 1) {
    return InvalidArgumentError(where + ": " + std::to_string(label) +
                                " is not 0 (first better), 1 (second better) or -1 (equal)");
  }
  return static_cast<int>(label);
}

std::string FrameUrl(const std::string& session_id, int64_t frame_id) {
  return "/api/v1/sessions/" + session_id + "/frames/" + std::to_string(frame_id);
}

std::string PercentEncode(std::string_view text) {
  static const char* hex = "0123456789ABCDEF";
  std::string out;
  for (unsigned char c : text) {
    if (std::isalnum(c) || c == '-' || c == '_' || c == '.' || c == '~') {
      out.push_back(static_cast<char>(c));
    } else {
      out.push_back('%');
      out.push_back(hex[c >> 4]);
      out.push_back(hex[c & 15]);
    }
  }
  return out;
}

json FrameJson(const std::string& session_id, int64_t frame_id,
               const std::optional<storage::StoredFrame>& frame) {
  json out = {{"id", frame_id}, {"url", FrameUrl(session_id, frame_id)}};
  if (frame) {
    out["env_id"] = frame->frame.env_id;
    out["episode_id"] = frame->frame.episode_id;
    out["step"] = frame->frame.step;
    out["width"] = frame->frame.width;
    out["height"] = frame->frame.height;
    out["encoding"] = storage::ImageEncodingName(frame->frame.encoding);
  }
  return out;
}

const char* Preferred(int label) { return label == 0 ? "first" : label == 1 ? "second" : "equal"; }

json LabelJson(const storage::StoredLabel& label, std::optional<int64_t> query_id, bool effective) {
  const storage::LabelRecord& r = label.record;
  return {{"id", label.id},
          {"query_id", query_id ? json(*query_id) : json(nullptr)},
          {"label", r.label},
          {"preferred", Preferred(r.label)},
          {"source_backend", r.source_backend},
          {"model", r.model},
          {"prompt_style", r.prompt_style},
          {"raw_answer", r.raw_answer},
          {"latency_ms", r.latency_ms},
          {"input_tokens", r.input_tokens},
          {"output_tokens", r.output_tokens},
          {"created_unix_ms", label.created_unix_ms},
          {"overrules_label_id",
           label.overrules_label_id ? json(*label.overrules_label_id) : json(nullptr)},
          {"effective", effective}};
}

class Handler {
 public:
  Handler(SessionManager* manager, const ApiRequest& request)
      : manager_(manager), request_(request) {}

  ApiReply Route() {
    const auto seg = Segments(request_.path);
    // seg: api v1 sessions [id [what [qid action]]]
    if (seg.size() < 3 || seg[0] != "api" || seg[1] != "v1" || seg[2] != "sessions") {
      return Error(404, "no API at " + request_.path.substr(0, 200) +
                            " (see docs/inspector.md for the paths)");
    }
    if (seg.size() == 3) return Only("GET", [&] { return Sessions(); });
    const std::string session_id(seg[3]);
    if (!SessionManager::ValidId(session_id)) {
      return Error(400, "session id: not 1-128 of [A-Za-z0-9._-]");
    }
    auto session = manager_->Get(session_id);
    if (!session.ok()) return Error(session.status());
    session_ = *session;
    if (seg.size() == 4) return Only("GET", [&] { return SessionDetail(); });
    const std::string_view what = seg[4];
    if (seg.size() == 5) {
      if (what == "timeline") return Only("GET", [&] { return Timeline(); });
      if (what == "queries") return Only("GET", [&] { return Queries(); });
      if (what == "queries:lease") return Only("POST", [&] { return LeaseForPerson(); });
      if (what == "envs") return Only("GET", [&] { return Envs(); });
      if (what == "trace") return Only("GET", [&] { return Trace(); });
    }
    if (seg.size() == 6 && what == "frames") {
      return Only("GET", [&] { return StoredFrame(seg[5]); });
    }
    if (seg.size() == 6 && what == "trace" && seg[5] == "frame") {
      return Only("GET", [&] { return TraceFrame(); });
    }
    if (seg.size() == 7 && what == "queries") {
      const std::string_view action = seg[6];
      if (action == "label" || action == "overrule") {
        return Only("POST", [&] { return LabelByPerson(seg[5], action == "overrule"); });
      }
      if (action == "skip") return Only("POST", [&] { return Skip(seg[5]); });
    }
    return Error(404, "no API at " + request_.path.substr(0, 200));
  }

 private:
  template <typename F>
  ApiReply Only(const char* method, F&& f) {
    if (request_.method != method &&
        !(std::string_view(method) == "GET" && request_.method == "HEAD")) {
      ApiReply reply = Error(405, request_.path.substr(0, 200) + " takes " + method + " only");
      return reply;
    }
    return f();
  }

  ApiReply Sessions() {
    json list = json::array();
    for (const auto& session : manager_->List()) {
      const SessionCounters c = session->counters();
      auto counts = manager_->CountQueries(session->id());
      auto created = manager_->CreatedUnixMs(session->id());
      list.push_back({{"id", session->id()},
                      {"goal", session->settings().goal},
                      {"model_version", session->models()->version()},
                      {"labels", c.labels_stored},
                      {"queries_pending", counts.ok() ? json(counts->pending) : json(nullptr)},
                      {"env_steps", c.frames},
                      {"created_unix_ms", created.ok() ? json(*created) : json(nullptr)}});
    }
    return Json({{"sessions", std::move(list)}});
  }

  ApiReply SessionDetail() {
    auto created = manager_->CreatedUnixMs(session_->id());
    auto counts = manager_->CountQueries(session_->id());
    v1::Session info;
    server::SessionToProto(*session_,
                           created.ok() ? std::optional<int64_t>(*created) : std::nullopt,
                           counts.ok() ? std::optional(*counts) : std::nullopt, &info);
    v1::ModelInfo model;
    auto labels = manager_->CountLabels(session_->id());
    server::ModelInfoToProto(*session_,
                             labels.ok() ? std::optional<int64_t>(*labels) : std::nullopt,
                             std::nullopt, &model);
    json out = ProtoToJson(info);
    out["goal"] = session_->settings().goal;
    out["model_version"] = session_->models()->version();
    out["created_unix_ms"] = created.ok() ? json(*created) : json(nullptr);
    out["model_info"] = ProtoToJson(model);
    if (counts.ok()) {
      out["queries"] = {{"pending", counts->pending},
                        {"leased", counts->leased},
                        {"labelled", counts->labelled},
                        {"failed", counts->failed}};
    }
    const auto& trace = session_->reward_trace();
    out["reward_trace"] = {{"enabled", trace.enabled()}, {"max_envs", trace.max_envs()}};
    return Json(out);
  }

  ApiReply Timeline() {
    json points = json::array();
    for (const TimelinePoint& p : session_->Timeline()) {
      v1::TrainingMetrics metrics;
      server::MetricsToProto(p.metrics, &metrics);
      points.push_back(
          {{"version", p.version},
           {"unix_ms", p.unix_ms},
           {"labels", p.labels_loaded},
           {"queries_pending", p.queries_pending < 0 ? json(nullptr) : json(p.queries_pending)},
           {"metrics", ProtoToJson(metrics)}});
    }
    return Json({{"points", std::move(points)}});
  }

  StatusOr<json> QueryJson(const storage::Query& q) {
    AR3L_ASSIGN_OR_RETURN(std::vector<storage::StoredLabel> labels,
                          manager_->ListLabelsOfQuery(q.id));
    // The effective label: the newest human overrule, else the query's own label.
    int64_t effective = labels.empty() ? 0 : labels.front().id;
    for (const auto& l : labels) {
      if (l.overrules_label_id) effective = l.id;
    }
    json label_list = json::array();
    for (const auto& l : labels) label_list.push_back(LabelJson(l, q.id, l.id == effective));
    auto frame = [&](int64_t id) {
      auto stored = manager_->GetFrame(session_->id(), id);
      return FrameJson(session_->id(), id,
                       stored.ok() ? std::optional(std::move(*stored)) : std::nullopt);
    };
    return json{{"id", q.id},
                {"status", storage::QueryStatusName(q.status)},
                {"created_unix_ms", q.created_unix_ms},
                {"updated_unix_ms", q.updated_unix_ms},
                {"attempts", q.attempts},
                {"last_error", q.last_error},
                {"labeler_id", q.labeler_id},
                {"lease_deadline_unix_ms",
                 q.lease_deadline_unix_ms ? json(*q.lease_deadline_unix_ms) : json(nullptr)},
                {"selected_by", q.selection.strategy},
                {"selection_score", q.selection.score && std::isfinite(*q.selection.score)
                                        ? json(*q.selection.score)
                                        : json(nullptr)},
                {"first_frame", frame(q.first_frame_id)},
                {"second_frame", frame(q.second_frame_id)},
                {"labels", std::move(label_list)}};
  }

  ApiReply Queries() {
    storage::QueryListFilter filter;
    if (auto status = Param(request_, "status")) {
      static const std::pair<const char*, storage::QueryStatus> kStatuses[] = {
          {"pending", storage::QueryStatus::kPending},
          {"leased", storage::QueryStatus::kLeased},
          {"labelled", storage::QueryStatus::kLabelled},
          {"failed", storage::QueryStatus::kFailed}};
      bool known = false;
      for (const auto& [name, value] : kStatuses) {
        if (*status == name) filter.status = value, known = true;
      }
      if (!known && !status->empty()) {
        return Error(400, "status: '" + status->substr(0, 40) +
                              "' is not pending, leased, labelled or failed");
      }
    }
    if (auto label = Param(request_, "label"); label && !label->empty()) {
      if (*label != "-1" && *label != "0" && *label != "1") {
        return Error(400, "label: '" + label->substr(0, 40) + "' is not -1, 0 or 1");
      }
      filter.label = std::stoi(*label);
    }
    if (auto source = Param(request_, "source"); source && !source->empty()) {
      if (source->size() > 256) return Error(400, "source: longer than 256 bytes");
      filter.source = *source;
    }
    if (auto before = Param(request_, "before"); before && !before->empty()) {
      auto id = ParseId(*before, "before");
      if (!id.ok()) return Error(id.status());
      filter.before_id = *id;
    }
    if (auto limit = Param(request_, "limit"); limit && !limit->empty()) {
      auto n = ParseId(*limit, "limit");
      if (!n.ok() || *n > InspectorApi::kMaxPageSize) {
        return Error(400, "limit: must be 1.." + std::to_string(InspectorApi::kMaxPageSize));
      }
      filter.limit = static_cast<int>(*n);
    }
    auto queries = manager_->ListQueries(session_->id(), filter);
    if (!queries.ok()) return Error(queries.status());
    json list = json::array();
    for (const storage::Query& q : *queries) {
      auto item = QueryJson(q);
      if (!item.ok()) return Error(item.status());
      list.push_back(std::move(*item));
    }
    const bool more = static_cast<int>(queries->size()) == filter.limit;
    return Json({{"goal", session_->settings().goal},
                 {"queries", std::move(list)},
                 {"next_before", more ? json(queries->back().id) : json(nullptr)}});
  }

  ApiReply LeaseForPerson() {
    auto leased = manager_->Lease(session_->id(), 1, InspectorApi::kPersonLeaseMs,
                                  InspectorApi::kPersonLabelerId);
    if (!leased.ok()) return Error(leased.status());
    if (leased->empty()) return Json({{"goal", session_->settings().goal}, {"query", nullptr}});
    auto item = QueryJson(leased->front().query);
    if (!item.ok()) return Error(item.status());
    return Json({{"goal", session_->settings().goal}, {"query", std::move(*item)}});
  }

  StatusOr<storage::Query> SessionQuery(std::string_view id_text) {
    AR3L_ASSIGN_OR_RETURN(int64_t id, ParseId(id_text, "query id"));
    auto queries = manager_->ListQueries(session_->id(),
                                         {std::nullopt, std::nullopt, std::nullopt, id + 1, 1});
    if (!queries.ok()) return queries.status();
    if (queries->empty() || queries->front().id != id) {
      return NotFoundError("query " + std::to_string(id) + " is not one of session " +
                           session_->id() + "'s");
    }
    return queries->front();
  }

  ApiReply LabelByPerson(std::string_view id_text, bool overrule) {
    auto query = SessionQuery(id_text);
    if (!query.ok()) return Error(query.status());
    json body;
    try {
      body = json::parse(request_.body);
    } catch (const json::exception&) {
      return Error(400, "body: not JSON; send {\"label\": 0 | 1 | -1}");
    }
    if (!body.is_object() || !body.contains("label")) {
      return Error(400,
                   "body: an object with \"label\": 0 (first better), 1 (second "
                   "better) or -1 (equal/unsure)");
    }
    auto label = ParseLabel(body["label"], "label");
    if (!label.ok()) return Error(label.status());
    auto stored = manager_->LabelByPerson(session_->id(), query->id, *label, overrule,
                                          InspectorApi::kPersonLabelerId);
    if (!stored.ok()) return Error(stored.status());
    return Json({{"label", LabelJson(*stored, query->id, true)}});
  }

  ApiReply Skip(std::string_view id_text) {
    auto query = SessionQuery(id_text);
    if (!query.ok()) return Error(query.status());
    if (query->status != storage::QueryStatus::kLeased ||
        query->labeler_id != InspectorApi::kPersonLabelerId) {
      return Error(409, "query " + std::to_string(query->id) +
                            " is not held by the inspector (status " +
                            storage::QueryStatusName(query->status) + ")");
    }
    auto released = manager_->FailQuery(query->id, "skipped in the inspector",
                                        /*count_attempt=*/false);
    if (!released.ok()) return Error(released.status());
    return Json({{"ok", true}});
  }

  ApiReply StoredFrame(std::string_view id_text) {
    auto id = ParseId(id_text, "frame id");
    if (!id.ok()) return Error(id.status());
    auto frame = manager_->GetFrame(session_->id(), *id);
    if (!frame.ok()) return Error(frame.status());
    ApiReply reply;
    switch (frame->frame.encoding) {
      case storage::ImageEncoding::kPng: reply.content_type = "image/png"; break;
      case storage::ImageEncoding::kJpeg: reply.content_type = "image/jpeg"; break;
      case storage::ImageEncoding::kRaw: {
        const storage::Frame& f = frame->frame;
        cv::Mat rgb(f.height, f.width, CV_8UC3, const_cast<char*>(f.data.data()));
        auto png = EncodeRgb(rgb, ImageEncoding::kPng);
        if (!png.ok()) return Error(png.status());
        reply.content_type = "image/png";
        reply.body = std::move(*png);
        return reply;
      }
    }
    reply.body = std::move(frame->frame.data);
    return reply;
  }

  ApiReply Envs() {
    json list = json::array();
    for (const auto& env : session_->reward_trace().Envs()) {
      list.push_back({{"env_id", env.env_id},
                      {"steps", env.steps},
                      {"last_step", env.last_step},
                      {"last_index", env.last_index}});
    }
    const RewardTrace& trace = session_->reward_trace();
    return Json({{"enabled", trace.enabled()},
                 {"max_envs", trace.max_envs()},
                 {"untraced_steps", trace.untraced_steps()},
                 {"envs", std::move(list)}});
  }

  ApiReply Trace() {
    auto env = Param(request_, "env");
    if (!env || env->empty()) return Error(400, "env: the env id is missing (?env=...)");
    auto steps = session_->reward_trace().Steps(*env);
    if (!steps) return Error(404, "env '" + env->substr(0, 256) + "' has no reward trace");
    json list = json::array();
    const std::string base = "/api/v1/sessions/" + session_->id() +
                             "/trace/frame?env=" + PercentEncode(*env) + "&index=";
    auto number = [](float v) { return std::isfinite(v) ? json(v) : json(nullptr); };
    for (const RewardTrace::Step& s : *steps) {
      list.push_back({{"index", s.index},
                      {"episode_id", s.episode_id},
                      {"step", s.step},
                      {"absolute", number(s.rewards.absolute)},
                      {"relative", number(s.rewards.relative)},
                      {"dual", number(s.rewards.dual)},
                      {"model_version", s.rewards.model_version},
                      {"frame_url", base + std::to_string(s.index)}});
    }
    return Json({{"env_id", *env}, {"steps", std::move(list)}});
  }

  ApiReply TraceFrame() {
    auto env = Param(request_, "env");
    auto index_text = Param(request_, "index");
    if (!env || env->empty()) return Error(400, "env: the env id is missing (?env=...)");
    if (!index_text) return Error(400, "index: missing (?index=N)");
    uint64_t index = 0;
    if (index_text->empty() || index_text->size() > 18 ||
        index_text->find_first_not_of("0123456789") != std::string::npos) {
      return Error(400, "index: not a step index");
    }
    index = std::stoull(*index_text);
    const RewardTrace& trace = session_->reward_trace();
    auto rgb = trace.Frame(*env, index);
    if (!rgb) return Error(404, "env '" + env->substr(0, 256) + "' has no frame " + *index_text);
    cv::Mat mat(trace.frame_height(), trace.frame_width(), CV_8UC3, rgb->data());
    auto png = EncodeRgb(mat, ImageEncoding::kPng);
    if (!png.ok()) return Error(png.status());
    ApiReply reply;
    reply.content_type = "image/png";
    reply.body = std::move(*png);
    return reply;
  }

  SessionManager* const manager_;
  const ApiRequest& request_;
  std::shared_ptr<Session> session_;
};

}  // namespace

InspectorApi::InspectorApi(SessionManager* manager, std::string auth_token)
    : manager_(manager), auth_token_(std::move(auth_token)) {}

ApiReply InspectorApi::Handle(const ApiRequest& request) const {
  if (!auth_token_.empty()) {
    constexpr std::string_view kBearer = "Bearer ";
    const std::string& header = request.authorization;
    if (header.size() <= kBearer.size() || header.compare(0, kBearer.size(), kBearer) != 0) {
      return Error(401, "this server needs \"Authorization: Bearer <token>\"");
    }
    if (!TokensEqual(header.substr(kBearer.size()), auth_token_)) {
      return Error(401, "the bearer token is not this server's");
    }
  }
  try {
    return Handler(manager_, request).Route();
  } catch (const std::exception& e) {
    return Error(500, std::string("internal error: ") + e.what());
  }
}

}  // namespace ar3l::reward::inspector

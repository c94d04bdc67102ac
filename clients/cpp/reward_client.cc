#include "clients/cpp/reward_client.h"

#include <grpcpp/create_channel.h>
#include <grpcpp/security/credentials.h>
#include <grpcpp/support/channel_arguments.h>

#include <random>
#include <thread>
#include <utility>

#include "clients/cpp/internal.h"

namespace ar3l::client {
namespace {

using std::chrono::milliseconds;

Error InvalidArgument(std::string message) {
  return Error{grpc::StatusCode::INVALID_ARGUMENT, std::move(message)};
}

std::optional<Error> ValidateOptions(const std::string& address, const ClientOptions& options) {
  if (address.empty()) return InvalidArgument("address: must not be empty");
  if (!internal::IsLegalMetadataValue(options.bearer_token)) {
    return InvalidArgument("bearer_token: only printable ASCII can be sent as metadata");
  }
  if (options.max_message_bytes <= 0) return InvalidArgument("max_message_bytes: must be > 0");
  if (options.tls && options.tls->client_cert_pem.empty() != options.tls->client_key_pem.empty()) {
    return InvalidArgument("tls: client_cert_pem and client_key_pem go together");
  }
  return std::nullopt;
}

std::shared_ptr<grpc::ChannelCredentials> Credentials(const ClientOptions& options) {
  if (!options.tls) return grpc::InsecureChannelCredentials();
  grpc::SslCredentialsOptions ssl;
  ssl.pem_root_certs = options.tls->root_ca_pem;
  ssl.pem_cert_chain = options.tls->client_cert_pem;
  ssl.pem_private_key = options.tls->client_key_pem;
  return grpc::SslCredentials(ssl);
}

grpc::ChannelArguments ChannelArgs(const ClientOptions& options) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(options.max_message_bytes);
  args.SetMaxSendMessageSize(options.max_message_bytes);
  if (options.tls && !options.tls->server_name_override.empty()) {
    args.SetSslTargetNameOverride(options.tls->server_name_override);
  }
  return args;
}

// One unary call: context, call, status to Result.
template <typename Stub, typename Request, typename Response>
Result<Response> Unary(Stub* stub,
                       grpc::Status (Stub::*method)(grpc::ClientContext*, const Request&,
                                                    Response*),
                       const Request& request, const ClientOptions& options, milliseconds deadline,
                       const std::string& session_id = "") {
  grpc::ClientContext context;
  internal::PrepareContext(&context, options.bearer_token, deadline, session_id);
  Response response;
  const grpc::Status status = (stub->*method)(&context, request, &response);
  if (!status.ok()) return Error::FromStatus(status);
  return response;
}

// The session all labels of `request` name, or "" (query ids, mixed sessions).
std::string CommonSessionId(const v1::IngestLabelsRequest& request) {
  std::string common;
  for (const v1::LabelRecord& label : request.labels()) {
    if (!label.has_inline_pair()) return "";
    const std::string& id = label.inline_pair().session_id();
    if (!common.empty() && id != common) return "";
    common = id;
  }
  return common;
}

void FillProvenance(const LabelProvenance& provenance, v1::LabelRecord* record) {
  record->set_source_backend(provenance.source_backend);
  record->set_model(provenance.model);
  record->set_prompt_style(provenance.prompt_style);
  record->set_raw_answer(provenance.raw_answer);
  record->set_latency_ms(provenance.latency_ms);
  record->set_input_tokens(provenance.input_tokens);
  record->set_output_tokens(provenance.output_tokens);
}

LabelOutcome ToLabelOutcome(const v1::IngestLabelsResponse::Item& item) {
  LabelOutcome outcome;
  switch (item.outcome()) {
    case v1::IngestLabelsResponse::Item::ACCEPTED:
      outcome.kind = LabelOutcome::Kind::kAccepted;
      break;
    case v1::IngestLabelsResponse::Item::DUPLICATE:
      outcome.kind = LabelOutcome::Kind::kDuplicate;
      break;
    default: outcome.kind = LabelOutcome::Kind::kRejected;
  }
  outcome.reason = item.reason();
  if (item.outcome() == v1::IngestLabelsResponse::Item::OUTCOME_UNSPECIFIED &&
      outcome.reason.empty()) {
    outcome.reason = "the server gave no outcome";
  }
  outcome.label_id = item.label_id();
  return outcome;
}

LeasedQuery ToLeasedQuery(v1::Query* query) {
  LeasedQuery out;
  out.id = query->id();
  out.session_id = std::move(*query->mutable_session_id());
  out.goal = std::move(*query->mutable_goal());
  out.first = std::move(*query->mutable_first());
  out.second = std::move(*query->mutable_second());
  if (query->has_ground_truth_first()) out.ground_truth_first = query->ground_truth_first();
  if (query->has_ground_truth_second()) out.ground_truth_second = query->ground_truth_second();
  out.lease_deadline_unix_ms = query->lease_deadline_unix_ms();
  out.attempts = query->attempts();
  return out;
}

FailOutcome ToFailOutcome(const v1::FailQueriesResponse::Item& item) {
  FailOutcome out;
  if (item.has_error()) {
    out.error = Error::FromCode(item.error().code(), item.error().message());
  } else if (item.result_case() == v1::FailQueriesResponse::Item::kStatus) {
    out.status = item.status();
  } else {
    out.error = Error{grpc::StatusCode::INTERNAL, "neither a status nor an error"};
  }
  return out;
}

}  // namespace

RewardClient::RewardClient(std::shared_ptr<grpc::Channel> channel, ClientOptions options)
    : channel_(std::move(channel)),
      stub_(v1::RewardService::NewStub(channel_)),
      health_(grpc::health::v1::Health::NewStub(channel_)),
      options_(std::move(options)) {}

Result<RewardClient> RewardClient::Connect(const std::string& address, ClientOptions options) {
  if (auto error = ValidateOptions(address, options)) return *error;
  auto channel = grpc::CreateCustomChannel(address, Credentials(options), ChannelArgs(options));
  if (channel == nullptr) return InvalidArgument("address: cannot create a channel to " + address);
  return RewardClient(std::move(channel), std::move(options));
}

Result<ServingStatus> RewardClient::HealthCheck(const std::string& service) const {
  grpc::health::v1::HealthCheckRequest request;
  request.set_service(service);
  auto response = Unary(health_.get(), &grpc::health::v1::Health::Stub::Check, request, options_,
                        options_.default_deadline);
  if (!response.ok()) return response.error();
  return response->status();
}

namespace {

// "s-" and 16 random hex digits, the form of the server's own ids.
std::string RandomSessionId() {
  static constexpr char kHex[] = "0123456789abcdef";
  std::random_device device;
  std::mt19937_64 rng((uint64_t{device()} << 32) ^ device());
  std::string id = "s-";
  for (int i = 0; i < 16; ++i) id += kHex[rng() % 16];
  return id;
}

}  // namespace

Result<v1::Session> RewardClient::CreateSession(const std::string& session_id,
                                                const v1::SessionConfig& config) const {
  // An empty id is chosen here, so that the call carries the ar3l-session-id metadata a
  // session-routing proxy hashes on (docs/scaling.md).
  const std::string id = session_id.empty() ? RandomSessionId() : session_id;
  v1::CreateSessionRequest request;
  request.set_session_id(id);
  *request.mutable_config() = config;
  return Unary(stub_.get(), &v1::RewardService::Stub::CreateSession, request, options_,
               options_.default_deadline, id);
}

Result<v1::Session> RewardClient::GetSession(const std::string& session_id) const {
  v1::GetSessionRequest request;
  request.set_session_id(session_id);
  return Unary(stub_.get(), &v1::RewardService::Stub::GetSession, request, options_,
               options_.default_deadline, session_id);
}

Result<v1::ListSessionsResponse> RewardClient::ListSessions(uint32_t page_size,
                                                            const std::string& page_token) const {
  v1::ListSessionsRequest request;
  request.set_page_size(page_size);
  request.set_page_token(page_token);
  return Unary(stub_.get(), &v1::RewardService::Stub::ListSessions, request, options_,
               options_.default_deadline);
}

Result<std::vector<v1::Session>> RewardClient::ListAllSessions() const {
  std::vector<v1::Session> sessions;
  std::string token;
  do {
    auto page = ListSessions(0, token);
    if (!page.ok()) return page.error();
    for (v1::Session& session : *page->mutable_sessions()) sessions.push_back(std::move(session));
    if (!page->next_page_token().empty() && page->next_page_token() == token) {
      return Error{grpc::StatusCode::INTERNAL, "ListSessions returned the same page token twice"};
    }
    token = page->next_page_token();
  } while (!token.empty());
  return sessions;
}

Result<void> RewardClient::DeleteSession(const std::string& session_id) const {
  v1::DeleteSessionRequest request;
  request.set_session_id(session_id);
  auto response = Unary(stub_.get(), &v1::RewardService::Stub::DeleteSession, request, options_,
                        options_.default_deadline, session_id);
  if (!response.ok()) return response.error();
  return {};
}

Result<RewardBatch> RewardClient::ComputeRewards(const std::string& session_id,
                                                 std::vector<v1::Observation> observations,
                                                 uint64_t request_id) const {
  v1::ComputeRewardsRequest request;
  request.set_session_id(session_id);
  request.set_request_id(request_id);
  request.mutable_observations()->Reserve(static_cast<int>(observations.size()));
  for (v1::Observation& observation : observations) {
    *request.add_observations() = std::move(observation);
  }
  return ComputeRewards(request);
}

Result<RewardBatch> RewardClient::ComputeRewards(const v1::ComputeRewardsRequest& request) const {
  auto response = Unary(stub_.get(), &v1::RewardService::Stub::ComputeRewards, request, options_,
                        options_.default_deadline, request.session_id());
  if (!response.ok()) return response.error();
  if (auto error = internal::CheckItemCount(response->items_size(), request.observations_size(),
                                            "observations")) {
    return *error;
  }
  return internal::ToRewardBatch(*response);
}

Result<RelabelResult> RewardClient::Relabel(const std::string& session_id,
                                            const std::vector<v1::Observation>& observations,
                                            std::optional<uint64_t> min_model_version,
                                            size_t per_message) const {
  per_message = std::max<size_t>(1, std::min<size_t>(per_message, 4096));
  grpc::ClientContext context;
  internal::PrepareContext(&context, options_.bearer_token, milliseconds(0), session_id);
  auto call = stub_->RelabelRewards(&context);
  // Requests go out on their own thread while this one reads the answers, so that neither
  // side waits for the other's flow-control window.
  std::thread writer([&] {
    for (size_t begin = 0, index = 0; begin < observations.size() || index == 0;
         begin += per_message, ++index) {
      v1::RelabelRewardsRequest request;
      if (index == 0) {
        request.set_session_id(session_id);
        if (min_model_version) request.set_min_model_version(*min_model_version);
      }
      request.set_request_id(index);
      const size_t end = std::min(observations.size(), begin + per_message);
      for (size_t i = begin; i < end; ++i) *request.add_observations() = observations[i];
      if (!call->Write(request)) break;  // the call ended: Finish says why
      if (end == observations.size()) break;
    }
    call->WritesDone();
  });
  RelabelResult result;
  result.items.reserve(observations.size());
  v1::RelabelRewardsResponse response;
  while (call->Read(&response)) {
    result.model_version = response.model_version();
    for (int i = 0; i < response.items_size(); ++i) {
      result.items.push_back(
          internal::ToRewardItemAt(response.items(i), static_cast<int>(result.items.size())));
    }
  }
  writer.join();
  const grpc::Status status = call->Finish();
  if (!status.ok()) return Error::FromStatus(status);
  if (auto error =
          internal::CheckItemCount(static_cast<int>(result.items.size()),
                                   static_cast<int>(observations.size()), "observations")) {
    return *error;
  }
  return result;
}

RewardStream RewardClient::OpenStream(const std::string& session_id,
                                      std::chrono::milliseconds deadline) const {
  return internal::StartStream(channel_, stub_.get(), options_.bearer_token, session_id, deadline);
}

Result<std::vector<LeasedQuery>> RewardClient::LeaseQueries(const std::string& session_id,
                                                            uint32_t max_queries, uint32_t lease_ms,
                                                            const std::string& labeler_id,
                                                            uint32_t max_wait_ms) const {
  v1::LeaseQueriesRequest request;
  request.set_session_id(session_id);
  request.set_max_queries(max_queries);
  request.set_lease_ms(lease_ms);
  request.set_labeler_id(labeler_id);
  request.set_max_wait_ms(max_wait_ms);
  milliseconds deadline = options_.default_deadline;
  if (deadline.count() > 0) deadline += milliseconds(max_wait_ms);
  auto response = Unary(stub_.get(), &v1::RewardService::Stub::LeaseQueries, request, options_,
                        deadline, session_id);
  if (!response.ok()) return response.error();
  std::vector<LeasedQuery> queries;
  queries.reserve(response->queries_size());
  for (v1::Query& query : *response->mutable_queries()) queries.push_back(ToLeasedQuery(&query));
  return queries;
}

Result<std::vector<LabelOutcome>> RewardClient::IngestLabels(
    const std::vector<QueryLabel>& labels) const {
  v1::IngestLabelsRequest request;
  std::string common = labels.empty() ? "" : labels.front().session_id;
  for (const QueryLabel& label : labels) {
    v1::LabelRecord* record = request.add_labels();
    record->set_query_id(label.query_id);
    record->set_label(label.label);
    FillProvenance(label.provenance, record);
    if (label.session_id != common) common.clear();
  }
  return IngestLabels(request, common);
}

Result<std::vector<LabelOutcome>> RewardClient::IngestLabels(
    const std::vector<PairLabel>& labels) const {
  v1::IngestLabelsRequest request;
  for (const PairLabel& label : labels) {
    v1::LabelRecord* record = request.add_labels();
    v1::InlinePair* pair = record->mutable_inline_pair();
    pair->set_session_id(label.session_id);
    *pair->mutable_first() = label.first;
    *pair->mutable_second() = label.second;
    if (label.ground_truth_first) pair->set_ground_truth_first(*label.ground_truth_first);
    if (label.ground_truth_second) pair->set_ground_truth_second(*label.ground_truth_second);
    record->set_label(label.label);
    FillProvenance(label.provenance, record);
  }
  return IngestLabels(request);
}

Result<std::vector<LabelOutcome>> RewardClient::IngestLabels(
    const v1::IngestLabelsRequest& request, const std::string& routing_session_id) const {
  const std::string session_id =
      routing_session_id.empty() ? CommonSessionId(request) : routing_session_id;
  auto response = Unary(stub_.get(), &v1::RewardService::Stub::IngestLabels, request, options_,
                        options_.default_deadline, session_id);
  if (!response.ok()) return response.error();
  if (auto error =
          internal::CheckItemCount(response->items_size(), request.labels_size(), "labels")) {
    return *error;
  }
  std::vector<LabelOutcome> outcomes;
  outcomes.reserve(response->items_size());
  for (const auto& item : response->items()) outcomes.push_back(ToLabelOutcome(item));
  return outcomes;
}

Result<std::vector<FailOutcome>> RewardClient::FailQueries(
    const std::vector<QueryFailure>& failures, const std::string& labeler_id, bool release) const {
  v1::FailQueriesRequest request;
  request.set_labeler_id(labeler_id);
  request.set_release(release);
  for (const QueryFailure& failure : failures) {
    v1::QueryFailure* out = request.add_failures();
    out->set_query_id(failure.query_id);
    out->set_reason(failure.reason);
  }
  auto response = Unary(stub_.get(), &v1::RewardService::Stub::FailQueries, request, options_,
                        options_.default_deadline);
  if (!response.ok()) return response.error();
  if (auto error =
          internal::CheckItemCount(response->items_size(), request.failures_size(), "failures")) {
    return *error;
  }
  std::vector<FailOutcome> outcomes;
  outcomes.reserve(response->items_size());
  for (const auto& item : response->items()) outcomes.push_back(ToFailOutcome(item));
  return outcomes;
}

Result<v1::ModelInfo> RewardClient::GetModelInfo(const std::string& session_id) const {
  v1::GetModelInfoRequest request;
  request.set_session_id(session_id);
  return Unary(stub_.get(), &v1::RewardService::Stub::GetModelInfo, request, options_,
               options_.default_deadline, session_id);
}

Result<v1::ModelInfo> RewardClient::Train(const std::string& session_id, uint32_t updates) const {
  v1::TrainRequest request;
  request.set_session_id(session_id);
  request.set_updates(updates);
  return Unary(stub_.get(), &v1::RewardService::Stub::Train, request, options_,
               options_.long_call_deadline, session_id);
}

Result<v1::Checkpoint> RewardClient::ExportCheckpoint(const std::string& session_id,
                                                      std::optional<uint64_t> version) const {
  v1::ExportCheckpointRequest request;
  request.set_session_id(session_id);
  if (version) request.set_version(*version);
  return Unary(stub_.get(), &v1::RewardService::Stub::ExportCheckpoint, request, options_,
               options_.long_call_deadline, session_id);
}

Result<v1::ModelInfo> RewardClient::ImportCheckpoint(const v1::Checkpoint& checkpoint) const {
  return Unary(stub_.get(), &v1::RewardService::Stub::ImportCheckpoint, checkpoint, options_,
               options_.long_call_deadline, checkpoint.session_id());
}

Result<v1::Stats> RewardClient::GetStats(const std::string& session_id) const {
  v1::GetStatsRequest request;
  request.set_session_id(session_id);
  return Unary(stub_.get(), &v1::RewardService::Stub::GetStats, request, options_,
               options_.default_deadline, session_id);
}

}  // namespace ar3l::client

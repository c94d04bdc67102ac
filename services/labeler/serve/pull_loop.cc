#include "services/labeler/serve/pull_loop.h"

#include <chrono>

#include "common/log.h"
#include "services/server_support/proto_image.h"

namespace ar3l::labeler {
namespace {

void Log(const char* level, const std::string& event, const std::string& fields) {
  LogEvent("labeler", level, event, fields);
}

std::string ErrorText(const client::Error& error) { return error.ToString(); }

}  // namespace

StatusOr<std::unique_ptr<PullLoop>> PullLoop::Create(Labeler* labeler, PullOptions options) {
  if (options.reward_servers.empty()) return InvalidArgumentError("--reward-server: none given");
  if (options.in_flight < 1 || options.in_flight > 1024) {
    return InvalidArgumentError("--in-flight must be in [1, 1024]");
  }
  std::vector<Server> servers;
  for (const std::string& address : options.reward_servers) {
    auto connected = client::RewardClient::Connect(address, options.client);
    if (!connected.ok()) {
      return InvalidArgumentError("--reward-server " + address + ": " + connected.error().message);
    }
    servers.push_back({address, std::make_unique<client::RewardClient>(std::move(*connected))});
  }
  return std::unique_ptr<PullLoop>(new PullLoop(labeler, std::move(options), std::move(servers)));
}

PullLoop::PullLoop(Labeler* labeler, PullOptions options, std::vector<Server> servers)
    : labeler_(labeler), options_(std::move(options)), servers_(std::move(servers)) {}

PullLoop::~PullLoop() { Stop(); }

void PullLoop::Start() {
  if (started_.exchange(true)) return;
  for (int i = 0; i < options_.in_flight; ++i) threads_.emplace_back([this] { WorkerLoop(); });
  for (Server& server : servers_) threads_.emplace_back([this, &server] { LeaseLoop(&server); });
}

void PullLoop::Stop() {
  if (stopping_.exchange(true)) {
    for (std::thread& thread : threads_) {
      if (thread.joinable()) thread.join();
    }
    return;
  }
  labeler_->WakeAll();
  changed_.SignalAll();
  for (std::thread& thread : threads_) {
    if (thread.joinable()) thread.join();
  }
  // Queries leased but never started go back too.
  std::deque<Work> left;
  {
    MutexLock lock(&mutex_);
    left.swap(queue_);
  }
  for (Work& work : left) {
    GiveBack(work.server, {{work.query.id, "labeler shutting down"}}, /*release=*/true);
  }
}

std::string PullLoop::stop_reason() const {
  MutexLock lock(&mutex_);
  return stop_reason_;
}

bool PullLoop::CheckStopCondition() {
  std::string reason;
  if (labeler_->budget().exhausted()) {
    reason = "budget exhausted: " + labeler_->budget().reason();
  } else {
    const Backend* backend = options_.backend.empty() ? labeler_->backends().front().get()
                                                      : labeler_->FindBackend(options_.backend);
    if (backend != nullptr && backend->paused()) {
      reason = "backend " + backend->config().kind + " paused: " + backend->pause_reason();
    }
  }
  if (reason.empty()) return false;
  MutexLock lock(&mutex_);
  if (stop_reason_.empty()) {
    stop_reason_ = reason;
    Log("warning", "leasing_stopped", "\"reason\":" + JsonQuoted(reason));
  }
  return true;
}

void PullLoop::LeaseLoop(Server* server) {
  auto backoff = std::chrono::milliseconds(250);
  while (!stopping_.load()) {
    if (CheckStopCondition()) {
      MutexLock lock(&mutex_);
      changed_.WaitFor(&mutex_, std::chrono::milliseconds(500),
                       [this] { return stopping_.load(); });
      continue;
    }
    int free_slots;
    {
      MutexLock lock(&mutex_);
      // Lease only what idle workers can start on now: a leased query waiting in our queue
      // is a query no other labeler can take.
      changed_.Wait(&mutex_, [this] {
        mutex_.AssertHeld();
        return stopping_.load() || busy_ + static_cast<int>(queue_.size()) < options_.in_flight;
      });
      if (stopping_.load()) break;
      free_slots = options_.in_flight - busy_ - static_cast<int>(queue_.size());
    }
    auto leased = server->client->LeaseQueries(
        options_.session_id, static_cast<uint32_t>(std::min(free_slots, 1000)), options_.lease_ms,
        options_.labeler_id, options_.max_wait_ms);
    if (!leased.ok()) {
      Log("warning", "lease_failed",
          "\"server\":" + JsonQuoted(server->address) +
              ",\"error\":" + JsonQuoted(ErrorText(leased.error())));
      MutexLock lock(&mutex_);
      changed_.WaitFor(&mutex_, backoff, [this] { return stopping_.load(); });
      backoff = std::min(backoff * 2, std::chrono::milliseconds(10'000));
      continue;
    }
    backoff = std::chrono::milliseconds(250);
    if (leased->empty()) continue;  // the long poll already waited
    labeler_->counters().queries_leased.fetch_add(leased->size());
    {
      MutexLock lock(&mutex_);
      for (client::LeasedQuery& query : *leased) queue_.push_back({server, std::move(query)});
    }
    changed_.SignalAll();
  }
}

void PullLoop::WorkerLoop() {
  while (true) {
    Work work;
    {
      MutexLock lock(&mutex_);
      changed_.Wait(&mutex_, [this] {
        mutex_.AssertHeld();
        return stopping_.load() || !queue_.empty();
      });
      if (stopping_.load()) return;
      work = std::move(queue_.front());
      queue_.pop_front();
      ++busy_;
    }
    Handle(work);
    {
      MutexLock lock(&mutex_);
      --busy_;
    }
    changed_.SignalAll();
  }
}

void PullLoop::Handle(Work& work) {
  const client::LeasedQuery& query = work.query;
  PairRequest request;
  request.goal = query.goal;
  auto first = ViewOfProtoImage(query.first, "first");
  auto second = ViewOfProtoImage(query.second, "second");
  if (!first.ok() || !second.ok()) {
    GiveBack(work.server, {{query.id, (first.ok() ? second : first).status().ToString()}});
    return;
  }
  request.first = *first;
  request.second = *second;
  request.backend = options_.backend;
  request.ground_truth_first = query.ground_truth_first;
  request.ground_truth_second = query.ground_truth_second;
  request.cancel = &stopping_;
  StatusOr<PairResult> result = labeler_->LabelPair(request);
  if (!result.ok()) {
    const bool shutting_down = result.status().code() == StatusCode::kCancelled;
    GiveBack(work.server,
             {{query.id, shutting_down ? "labeler shutting down" : result.status().ToString()}},
             /*release=*/shutting_down);
    if (!shutting_down) {
      Log("warning", "label_failed",
          "\"query_id\":" + std::to_string(query.id) +
              ",\"error\":" + JsonQuoted(result.status().ToString()));
    }
    return;
  }
  if (!result->label) {
    // A failed attempt (release = false), inconsistent answers too: with the response cache a
    // new lease gets the same two answers, so the server's attempt cap must end the query
    // (FAILED) instead of it going round forever.
    if (result->inconsistent) {
      Log("info", "inconsistent_answers",
          "\"query_id\":" + std::to_string(query.id) +
              ",\"reason\":" + JsonQuoted(result->invalid_reason));
    }
    GiveBack(work.server, {{query.id, result->invalid_reason}});
    return;
  }
  client::QueryLabel label;
  label.query_id = query.id;
  label.session_id = query.session_id;  // routing through a session proxy
  label.label = *result->label;
  label.provenance.source_backend = result->source_backend;
  label.provenance.model = result->model;
  label.provenance.prompt_style = result->prompt_style;
  for (size_t i = 0; i < result->raw_answers.size(); ++i) {
    if (i > 0) label.provenance.raw_answer += "\n\n";
    label.provenance.raw_answer += result->raw_answers[i];
  }
  label.provenance.latency_ms = result->latency_ms;
  label.provenance.input_tokens = result->input_tokens;
  label.provenance.output_tokens = result->output_tokens;
  // The label is paid for: try hard to deliver it (the server may be restarting).
  for (int attempt = 0; attempt < 5; ++attempt) {
    auto outcomes = work.server->client->IngestLabels(std::vector<client::QueryLabel>{label});
    if (outcomes.ok() && outcomes->size() == 1) {
      const client::LabelOutcome& outcome = (*outcomes)[0];
      switch (outcome.kind) {
        case client::LabelOutcome::Kind::kAccepted:
          labeler_->counters().labels_accepted.fetch_add(1);
          break;
        case client::LabelOutcome::Kind::kDuplicate:
          labeler_->counters().labels_duplicate.fetch_add(1);
          break;
        case client::LabelOutcome::Kind::kRejected:
          labeler_->counters().labels_rejected.fetch_add(1);
          Log("warning", "label_rejected",
              "\"query_id\":" + std::to_string(query.id) +
                  ",\"reason\":" + JsonQuoted(outcome.reason));
          break;
      }
      return;
    }
    if (outcomes.ok()) break;
    Log("warning", "ingest_failed",
        "\"query_id\":" + std::to_string(query.id) +
            ",\"error\":" + JsonQuoted(ErrorText(outcomes.error())));
    if (stopping_.load()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(200 << attempt));
  }
  // Undelivered: the lease will expire and the query be asked again (from the cache).
}

void PullLoop::GiveBack(Server* server, const std::vector<client::QueryFailure>& failures,
                        bool release) {
  auto outcomes = server->client->FailQueries(failures, options_.labeler_id, release);
  if (!outcomes.ok()) {
    Log("warning", "fail_queries_failed",
        "\"server\":" + JsonQuoted(server->address) +
            ",\"error\":" + JsonQuoted(ErrorText(outcomes.error())));
    return;  // the leases expire on their own
  }
  labeler_->counters().queries_failed.fetch_add(failures.size());
}

}  // namespace ar3l::labeler

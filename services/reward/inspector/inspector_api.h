// The inspector's JSON API over the engine (docs/inspector.md): sessions, a session's config,
// counters and training timeline, its queries with their labels and frames, a person's labels
// and overrules, and each env's recent rewards. Transport-free: inspector_server.h feeds it
// requests and writes its replies, so every rule here (auth, ids, limits, codes) holds for any
// front end. Thread-safe: each request reads the engine's thread-safe views.
//
// Codes: 200; 400 a malformed id, parameter or body (the message names it); 401 a missing or
// wrong bearer token; 404 an unknown session, query, frame, env or path; 405 a known path with
// another method; 409 a label the query's state refuses (held by a labeler, labelled already,
// nothing to overrule); 500 anything else. Errors are {"error": {"code": N, "message": "..."}}.
#pragma once

#include <cstdint>
#include <map>
#include <string>

#include "services/reward/engine/session_manager.h"

namespace ar3l::reward::inspector {

struct ApiRequest {
  std::string method;                              // "GET", "POST", ...
  std::string path;                                // decoded, e.g. "/api/v1/sessions/s1/queries"
  std::multimap<std::string, std::string> params;  // decoded query parameters
  std::string body;
  std::string authorization;  // the Authorization header, "" when absent
};

struct ApiReply {
  int status = 200;
  std::string content_type = "application/json";
  std::string body;
};

class InspectorApi {
 public:
  // The labeler id a person's leases and labels carry.
  static constexpr char kPersonLabelerId[] = "inspector";
  // How long a query shown to the person is held for them (then a labeler may take it).
  static constexpr int64_t kPersonLeaseMs = 10 * 60 * 1000;
  static constexpr int kMaxPageSize = 200;

  // `auth_token` "" = no token needed. `manager` must outlive the API.
  InspectorApi(SessionManager* manager, std::string auth_token);

  ApiReply Handle(const ApiRequest& request) const;

 private:
  SessionManager* const manager_;
  const std::string auth_token_;
};

}  // namespace ar3l::reward::inspector

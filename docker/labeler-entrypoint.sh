#!/bin/sh
# Entrypoint of the ar3l-labeler image.
#
# With arguments they go to ar3l-labeler unchanged (`serve ...`, `batch ...`, `eval ...`).
# Without, it runs `ar3l-labeler serve` configured from the environment:
#
#   AR3L_REWARD_SERVER           reward server(s) to pull queries from, comma-separated
#                                (default reward-server:50051)
#   AR3L_LABELER_LISTEN          LabelerService address (default 0.0.0.0:50061)
#   AR3L_LABELER_METRICS_LISTEN  Prometheus /metrics, /healthz (default 0.0.0.0:9465; off = none)
#   AR3L_LABELER_DB              response cache database (default /data/ar3l-labeler.db)
#   AR3L_LABEL_BACKEND           scripted | gemini | openai | anthropic (default scripted)
#   AR3L_LABEL_MODEL             the VLM model, e.g. gemini-2.0-flash (VLM backends)
#   AR3L_LABEL_BASE_URL          API endpoint (proxies, OpenAI-compatible local servers)
#   AR3L_LABEL_PROMPT            S1 | S2 | S2+CoT | S1_2 | S2_2 (default: the labeler's, S1)
#   AR3L_VLM_API_KEY_FILE        file whose first line is the API key (e.g. a compose secret,
#                                /run/secrets/vlm_api_key); used when it exists and is not
#                                empty. Otherwise the labeler reads GEMINI_API_KEY,
#                                OPENAI_API_KEY or ANTHROPIC_API_KEY from the environment.
#   AR3L_SCRIPTED_CYCLIC_PERIOD  scripted teacher: ground truth is a phase on a cycle of this
#                                period (default 12, RingWorld; empty = a plain score)
#   AR3L_REWARD_AUTH_TOKEN_FILE  bearer token for the reward server (else $AR3L_AUTH_TOKEN)
#   AR3L_LABELER_ARGS            more flags, appended as they are (split on spaces)
set -eu

if [ "$#" -gt 0 ]; then
  exec ar3l-labeler "$@"
fi

set -- serve
old_ifs=$IFS
IFS=,
for server in ${AR3L_REWARD_SERVER:-reward-server:50051}; do
  [ -n "$server" ] && set -- "$@" --reward-server "$server"
done
IFS=$old_ifs
set -- "$@" --listen "${AR3L_LABELER_LISTEN:-0.0.0.0:50061}" \
  --metrics-listen "${AR3L_LABELER_METRICS_LISTEN:-0.0.0.0:9465}" \
  --db "${AR3L_LABELER_DB:-/data/ar3l-labeler.db}"
if [ -n "${AR3L_REWARD_AUTH_TOKEN_FILE:-}" ]; then
  set -- "$@" --reward-auth-token-file "$AR3L_REWARD_AUTH_TOKEN_FILE"
fi

backend="${AR3L_LABEL_BACKEND:-scripted}"
set -- "$@" --backend "$backend"
[ -n "${AR3L_LABEL_MODEL:-}" ] && set -- "$@" --model "$AR3L_LABEL_MODEL"
[ -n "${AR3L_LABEL_BASE_URL:-}" ] && set -- "$@" --base-url "$AR3L_LABEL_BASE_URL"
[ -n "${AR3L_LABEL_PROMPT:-}" ] && set -- "$@" --prompt "$AR3L_LABEL_PROMPT"
if [ "$backend" = scripted ]; then
  period="${AR3L_SCRIPTED_CYCLIC_PERIOD-12}"
  [ -n "$period" ] && set -- "$@" --scripted-cyclic-period "$period"
elif [ -n "${AR3L_VLM_API_KEY_FILE:-}" ] && [ -s "$AR3L_VLM_API_KEY_FILE" ]; then
  set -- "$@" --api-key-file "$AR3L_VLM_API_KEY_FILE"
fi

# shellcheck disable=SC2086  # word splitting of the extra flags is the point
exec ar3l-labeler "$@" ${AR3L_LABELER_ARGS:-}

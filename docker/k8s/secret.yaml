# Placeholders only: create the real Secret out of band, never commit keys, e.g.
#   kubectl -n ar3l create secret generic ar3l-secrets \
#     --from-file=auth-token=./token --from-file=vlm-api-key=./gemini.key
# auth-token: the bearer token every RewardService call must carry (reward servers, labelers).
# vlm-api-key: the labeler backend's API key (Gemini here; see docs/labelers.md).
apiVersion: v1
kind: Secret
metadata:
  name: ar3l-secrets
  namespace: ar3l
  labels:
    app.kubernetes.io/part-of: ar3l
type: Opaque
stringData:
  auth-token: REPLACE-WITH-A-LONG-RANDOM-TOKEN
  vlm-api-key: REPLACE-WITH-THE-VLM-API-KEY

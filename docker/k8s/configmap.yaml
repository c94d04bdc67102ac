# Config files of both binaries (key = value lines, the flag names without "--"; see
# docs/configuration.md). Mounted at /etc/ar3l.
apiVersion: v1
kind: ConfigMap
metadata:
  name: ar3l-config
  namespace: ar3l
  labels:
    app.kubernetes.io/part-of: ar3l
data:
  reward.conf: |
    listen = 0.0.0.0:50051
    db = /data/ar3l.db
    metrics-listen = 0.0.0.0:9464
    auth-token-file = /run/secrets/ar3l/auth-token
    shutdown-grace-seconds = 10
  labeler.conf: |
    # Every reward server replica, by its stable StatefulSet DNS name: the labeler leases from
    # each directly, not through the proxy, and returns each label to the replica that leased
    # it (query ids are per database).
    # Keep this list in step with the StatefulSet's replicas (docker/k8s/validate.py checks).
    reward-server = ar3l-reward-0.ar3l-reward.ar3l.svc.cluster.local:50051
    reward-server = ar3l-reward-1.ar3l-reward.ar3l.svc.cluster.local:50051
    reward-server = ar3l-reward-2.ar3l-reward.ar3l.svc.cluster.local:50051
    reward-auth-token-file = /run/secrets/ar3l/auth-token
    listen = 0.0.0.0:50061
    metrics-listen = 0.0.0.0:9465
    db = /data/ar3l-labeler.db
    in-flight = 8
    backend = gemini
    model = gemini-2.0-flash
    prompt = S1
    api-key-file = /run/secrets/ar3l/vlm-api-key

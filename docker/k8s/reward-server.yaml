# Reward servers: stateful per session (models, replay buffer and the SQLite database live with
# the replica that created the session), so a StatefulSet with one volume per replica and stable
# names ar3l-reward-0, ar3l-reward-1, ar3l-reward-2 (the three replicas of
# docker/compose.scale.yaml). The headless Service gives each pod a DNS name
# (ar3l-reward-N.ar3l-reward.ar3l.svc.cluster.local) for the proxy (proxy.yaml) and the labelers;
# it publishes ready pods only, so a replica that is down or starting resolves to NXDOMAIN and
# the proxy answers its sessions' calls with UNAVAILABLE.
# Changing `replicas` moves sessions between replicas under the hash: read docs/scaling.md first
# and render proxy-nginx.conf.in again and update configmap.yaml (labeler.conf) with it
# (docker/k8s/validate.py checks both).
apiVersion: v1
kind: Service
metadata:
  name: ar3l-reward
  namespace: ar3l
  labels:
    app.kubernetes.io/name: ar3l-reward
    app.kubernetes.io/part-of: ar3l
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: ar3l-reward
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
    - name: metrics
      port: 9464
      targetPort: metrics
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: ar3l-reward
  namespace: ar3l
  labels:
    app.kubernetes.io/name: ar3l-reward
    app.kubernetes.io/part-of: ar3l
spec:
  serviceName: ar3l-reward
  replicas: 3
  podManagementPolicy: Parallel
  selector:
    matchLabels:
      app.kubernetes.io/name: ar3l-reward
  template:
    metadata:
      labels:
        app.kubernetes.io/name: ar3l-reward
        app.kubernetes.io/part-of: ar3l
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      # SIGTERM: stop accepting, drain for shutdown-grace-seconds (10), then checkpoint every
      # session. Leave room for the checkpoints before the kubelet sends SIGKILL.
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: reward-server
          # Built by docker/Dockerfile (--target reward-server); push it to your registry.
          image: ar3l-reward-server:latest
          imagePullPolicy: IfNotPresent
          args: ["--config", "/etc/ar3l/reward.conf"]
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9464
          readinessProbe:
            grpc:
              port: 50051
              service: ar3l.v1.RewardService
            periodSeconds: 5
          livenessProbe:
            httpGet:
              path: /healthz
              port: metrics
            periodSeconds: 10
            failureThreshold: 6
          resources:
            # Size per docs/operations.md ("Sizing"): the engine uses the cores it is given
            # (--compute-threads defaults to all of them); each session's replay buffer can
            # reach its replay_bytes (256 MiB by default).
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /data
            - name: config
              mountPath: /etc/ar3l
              readOnly: true
            - name: secrets
              mountPath: /run/secrets/ar3l
              readOnly: true
            - name: tmp  # SQLite's temporary files: the root filesystem is read-only
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir: {}
        - name: config
          configMap:
            name: ar3l-config
            items:
              - key: reward.conf
                path: reward.conf
        - name: secrets
          secret:
            secretName: ar3l-secrets
            items:
              - key: auth-token
                path: auth-token
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            # The database keeps two frames per query and 3 checkpoints per session; size it
            # per docs/operations.md ("Sizing").
            storage: 20Gi

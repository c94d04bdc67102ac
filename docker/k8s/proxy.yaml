# The session-routing gRPC proxy (docker/scale/nginx.conf.in; the same proxy as
# docker/compose.scale.yaml): trainers connect to ar3l-proxy:50051 and nginx sends every call that
# carries the metadata `ar3l-session-id` (both AR3L clients send it, CreateSession included) to
# the replica that owns the session: split_clients over MurmurHash2 of the header, one equal part
# per StatefulSet replica, in the order ar3l-reward-0, -1, -2. The mapping is a pure function of
# the header and the replica list, so both proxy replicas route alike and a pod restart (of a
# proxy or a reward server) moves no session. Calls without the header (ListSessions, GetStats
# of all sessions, health) go to a random replica, which answers for its own sessions only.
#
# Replica names are resolved per call through the cluster DNS (the entrypoint writes the pod's
# first /etc/resolv.conf nameserver over @NAMESERVER@). The headless Service ar3l-reward
# publishes only ready pods (publishNotReadyAddresses is false by default), so while a replica
# is down or not yet ready its name is NXDOMAIN and nginx answers that replica's calls at once
# with the gRPC status UNAVAILABLE, naming the replica; a session never moves to another replica
# (its state lives on one), and the clients retry.
#
# The ConfigMap ar3l-proxy is made by kustomization.yaml's configMapGenerator from
# proxy-nginx.conf.in, which is exactly
#   docker/scale/render-proxy-config --listen 0.0.0.0:50051 --resolver @NAMESERVER@ \
#     --run-dir /tmp/ar3l-proxy --out docker/k8s/proxy-nginx.conf.in \
#     ar3l-reward-0.ar3l-reward.ar3l.svc.cluster.local:50051 \
#     ar3l-reward-1.ar3l-reward.ar3l.svc.cluster.local:50051 \
#     ar3l-reward-2.ar3l-reward.ar3l.svc.cluster.local:50051
# (docker/k8s/validate.py checks it, and `nginx -t` when nginx is installed). Render it again
# when the StatefulSet's replicas change (docs/scaling.md, changing the replica count).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: ar3l-proxy
  namespace: ar3l
  labels:
    app.kubernetes.io/name: ar3l-proxy
    app.kubernetes.io/part-of: ar3l
spec:
  # Stateless: any replica routes a session to the same reward server.
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: ar3l-proxy
  template:
    metadata:
      labels:
        app.kubernetes.io/name: ar3l-proxy
        app.kubernetes.io/part-of: ar3l
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      containers:
        - name: proxy
          # Built by docker/Dockerfile (--target proxy); push it to your registry. Its entrypoint
          # (docker/scale/proxy-entrypoint.sh) reads $AR3L_PROXY_CONF, by default
          # /etc/ar3l/nginx.conf.in: the ConfigMap below is mounted over the image's file.
          image: ar3l-proxy:latest
          imagePullPolicy: IfNotPresent
          ports:
            - name: grpc
              containerPort: 50051
          readinessProbe:
            tcpSocket:
              port: grpc
            periodSeconds: 5
          livenessProbe:
            tcpSocket:
              port: grpc
            periodSeconds: 10
            failureThreshold: 6
          resources:
            # One nginx worker (worker_processes 1): at most a core; buffers of the calls in
            # flight are its memory.
            requests:
              cpu: 250m
              memory: 64Mi
            limits:
              cpu: "1"
              memory: 256Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: config
              mountPath: /etc/ar3l
              readOnly: true
            - name: tmp  # /tmp/ar3l-proxy: the filled-in config, pid file and nginx's temp files
              mountPath: /tmp
      volumes:
        - name: config
          configMap:
            name: ar3l-proxy
            items:
              - key: nginx.conf.in
                path: nginx.conf.in
        - name: tmp
          emptyDir: {}
---
apiVersion: v1
kind: Service
metadata:
  name: ar3l-proxy
  namespace: ar3l
  labels:
    app.kubernetes.io/name: ar3l-proxy
    app.kubernetes.io/part-of: ar3l
spec:
  selector:
    app.kubernetes.io/name: ar3l-proxy
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc

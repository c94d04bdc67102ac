# Envoy in front of the reward servers: trainers connect to ar3l-envoy:50051 and every call that
# carries the metadata `ar3l-session-id` (both AR3L clients send it) is routed by a consistent
# hash of that header, so all calls of one session reach the replica that owns it. The ring is
# built from the replicas' stable names (use_hostname_for_hashing), not their pod IPs, so a pod
# restart does not move sessions. Calls without the header (ListSessions, server-wide GetStats)
# go to an arbitrary replica: send those to a replica directly.
apiVersion: v1
kind: ConfigMap
metadata:
  name: ar3l-envoy
  namespace: ar3l
  labels:
    app.kubernetes.io/name: ar3l-envoy
    app.kubernetes.io/part-of: ar3l
data:
  envoy.yaml: |
    admin:
      address:
        socket_address: {address: 127.0.0.1, port_value: 9901}
    static_resources:
      listeners:
        - name: grpc
          address:
            socket_address: {address: 0.0.0.0, port_value: 50051}
          filter_chains:
            - filters:
                - name: envoy.filters.network.http_connection_manager
                  typed_config:
                    "@type": type.googleapis.com/envoy.extensions.filters.network.http_connection_manager.v3.HttpConnectionManager
                    stat_prefix: ar3l
                    codec_type: HTTP2
                    # Reward streams are long-lived: no idle or stream timeouts.
                    stream_idle_timeout: 0s
                    route_config:
                      name: ar3l
                      virtual_hosts:
                        - name: ar3l
                          domains: ["*"]
                          routes:
                            - match: {prefix: /}
                              route:
                                cluster: ar3l_reward
                                timeout: 0s
                                hash_policy:
                                  - header: {header_name: ar3l-session-id}
                    http_filters:
                      - name: envoy.filters.http.router
                        typed_config:
                          "@type": type.googleapis.com/envoy.extensions.filters.http.router.v3.Router
      clusters:
        - name: ar3l_reward
          type: STRICT_DNS
          dns_refresh_rate: 5s
          lb_policy: RING_HASH
          common_lb_config:
            consistent_hashing_lb_config: {use_hostname_for_hashing: true}
          typed_extension_protocol_options:
            envoy.extensions.upstreams.http.v3.HttpProtocolOptions:
              "@type": type.googleapis.com/envoy.extensions.upstreams.http.v3.HttpProtocolOptions
              explicit_http_config:
                http2_protocol_options: {}
          # No active health checks and no retries on purpose: a session lives on one replica,
          # so a call for a replica that is down must fail (UNAVAILABLE, the client retries)
          # rather than move to another replica, where the session does not exist.
          load_assignment:
            cluster_name: ar3l_reward
            endpoints:
              - lb_endpoints:
                  # One entry per StatefulSet replica (docker/k8s/validate.py checks the count).
                  - endpoint:
                      hostname: ar3l-reward-0
                      address:
                        socket_address:
                          address: ar3l-reward-0.ar3l-reward.ar3l.svc.cluster.local
                          port_value: 50051
                  - endpoint:
                      hostname: ar3l-reward-1
                      address:
                        socket_address:
                          address: ar3l-reward-1.ar3l-reward.ar3l.svc.cluster.local
                          port_value: 50051
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: ar3l-envoy
  namespace: ar3l
  labels:
    app.kubernetes.io/name: ar3l-envoy
    app.kubernetes.io/part-of: ar3l
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: ar3l-envoy
  template:
    metadata:
      labels:
        app.kubernetes.io/name: ar3l-envoy
        app.kubernetes.io/part-of: ar3l
    spec:
      containers:
        - name: envoy
          image: envoyproxy/envoy:v1.31-latest
          args: ["-c", "/etc/envoy/envoy.yaml"]
          ports:
            - name: grpc
              containerPort: 50051
          readinessProbe:
            tcpSocket:
              port: grpc
            periodSeconds: 5
          securityContext:
            runAsNonRoot: true
            runAsUser: 101
            allowPrivilegeEscalation: false
          volumeMounts:
            - name: config
              mountPath: /etc/envoy
              readOnly: true
      volumes:
        - name: config
          configMap:
            name: ar3l-envoy
---
apiVersion: v1
kind: Service
metadata:
  name: ar3l-envoy
  namespace: ar3l
  labels:
    app.kubernetes.io/name: ar3l-envoy
    app.kubernetes.io/part-of: ar3l
spec:
  selector:
    app.kubernetes.io/name: ar3l-envoy
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc

# Labelers: stateless workers (leases expire if one dies; the response cache on its emptyDir is
# only a saving), so a Deployment scaled on the reward servers' pending queries. Each pod leases
# from every reward server replica listed in labeler.conf.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: ar3l-labeler
  namespace: ar3l
  labels:
    app.kubernetes.io/name: ar3l-labeler
    app.kubernetes.io/part-of: ar3l
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: ar3l-labeler
  template:
    metadata:
      labels:
        app.kubernetes.io/name: ar3l-labeler
        app.kubernetes.io/part-of: ar3l
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9465"
        prometheus.io/path: /metrics
    spec:
      # SIGTERM: stop leasing, give the pairs in flight back (FailQueries), stop in 2 s.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: labeler
          # Built by docker/Dockerfile (--target labeler); push it to your registry.
          image: ar3l-labeler:latest
          imagePullPolicy: IfNotPresent
          args: ["serve", "--config", "/etc/ar3l/labeler.conf"]
          ports:
            - name: grpc
              containerPort: 50061
            - name: metrics
              containerPort: 9465
          readinessProbe:
            grpc:
              port: 50061
              service: ar3l.v1.LabelerService
            periodSeconds: 5
          livenessProbe:
            httpGet:
              path: /healthz
              port: metrics
            periodSeconds: 10
            failureThreshold: 6
          resources:
            # Measured: ~100 MiB RSS and 2.2 ms of CPU per query (docs/benchmarks.md).
            requests:
              cpu: 250m
              memory: 256Mi
            limits:
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /data
            - name: tmp
              mountPath: /tmp
            - name: config
              mountPath: /etc/ar3l
              readOnly: true
            - name: secrets
              mountPath: /run/secrets/ar3l
              readOnly: true
      volumes:
        - name: data  # the response cache; lost with the pod
          emptyDir: {}
        - name: tmp
          emptyDir: {}
        - name: config
          configMap:
            name: ar3l-config
            items:
              - key: labeler.conf
                path: labeler.conf
        - name: secrets
          secret:
            secretName: ar3l-secrets
---
# Scales the labelers on the pending queries of all reward servers: the gauge
# ar3l_queries{status="pending"} summed over the replicas, served to the HPA as the external
# metric ar3l_pending_queries by prometheus-adapter (rule in docs/scaling.md). With KEDA instead,
# see keda/scaledobject.yaml.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: ar3l-labeler
  namespace: ar3l
  labels:
    app.kubernetes.io/name: ar3l-labeler
    app.kubernetes.io/part-of: ar3l
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: ar3l-labeler
  minReplicas: 1
  maxReplicas: 8
  metrics:
    - type: External
      external:
        metric:
          name: ar3l_pending_queries
        target:
          # Pending queries per labeler pod: two rounds of its in-flight = 8 pairs.
          type: AverageValue
          averageValue: "16"
  behavior:
    scaleDown:
      # Pending queries swing as sessions start, stop and labels come back: scale down slowly.
      stabilizationWindowSeconds: 300

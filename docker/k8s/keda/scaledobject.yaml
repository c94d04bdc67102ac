# The KEDA alternative to the HPA in labeler.yaml (use one of the two, not both): needs KEDA's
# CRDs in the cluster and a Prometheus that scrapes the reward servers. Not in
# kustomization.yaml; apply it separately after deleting the HPA.
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: ar3l-labeler
  namespace: ar3l
  labels:
    app.kubernetes.io/name: ar3l-labeler
    app.kubernetes.io/part-of: ar3l
spec:
  scaleTargetRef:
    name: ar3l-labeler
  minReplicaCount: 1
  maxReplicaCount: 8
  cooldownPeriod: 300
  triggers:
    - type: prometheus
      metadata:
        serverAddress: http://prometheus.monitoring.svc:9090
        query: sum(ar3l_queries{namespace="ar3l", status="pending"})
        threshold: "16"

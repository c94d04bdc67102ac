# Everything of AR3L lives in one namespace; the replicas' DNS names in configmap.yaml and
# proxy-nginx.conf.in (ar3l-reward-N.ar3l-reward.ar3l.svc.cluster.local) assume it is "ar3l".
apiVersion: v1
kind: Namespace
metadata:
  name: ar3l
  labels:
    app.kubernetes.io/part-of: ar3l

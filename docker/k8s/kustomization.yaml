# kubectl apply -k docker/k8s   (or: kubectl kustomize docker/k8s to see the result)
# Written for the oldest kustomize in use: Debian's kubectl 1.20 embeds kustomize v2.0.3, which
# has no per-generator `options` (kustomize v3+) but the global generatorOptions below.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: ar3l
resources:
  - namespace.yaml
  - secret.yaml
  - configmap.yaml
  - reward-server.yaml
  - proxy.yaml
  - labeler.yaml
# The proxy's nginx config: proxy-nginx.conf.in is docker/scale/render-proxy-config's output for
# the StatefulSet's replica names (the command is in proxy.yaml; validate.py checks it). A stable
# name (no content hash), as proxy.yaml refers to ConfigMap/ar3l-proxy: after editing the file,
# `kubectl -n ar3l rollout restart deployment/ar3l-proxy` (nginx reads its config at start).
generatorOptions:
  disableNameSuffixHash: true
  labels:
    app.kubernetes.io/name: ar3l-proxy
    app.kubernetes.io/part-of: ar3l
configMapGenerator:
  - name: ar3l-proxy
    files:
      - nginx.conf.in=proxy-nginx.conf.in

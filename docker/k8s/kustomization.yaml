# kubectl apply -k docker/k8s   (or: kubectl kustomize docker/k8s to see the result)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: ar3l
resources:
  - namespace.yaml
  - secret.yaml
  - configmap.yaml
  - reward-server.yaml
  - envoy.yaml
  - labeler.yaml

# hec on Kubernetes: the memory server as a StatefulSet (with shared-memory actors as sidecars
# in its pod), the learner as a StatefulSet, gRPC actors as a Deployment that `kubectl scale`
# grows, NetworkPolicies around them. Tokens (Secret hec-tokens) and TLS (Secret hec-tls) are
# created by you or cert-manager, never generated here (docs/deploy.md).
# Render: kubectl kustomize deploy/k8s/overlays/cluster
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs:
      app.kubernetes.io/part-of: hec
    includeSelectors: false
resources:
  - memory.yaml
  - learner.yaml
  - actor-grpc.yaml
  - actor-gym.yaml
  - network-policy.yaml
configMapGenerator:
  - name: hec-config
    files:
      - hec.toml
images:
  - name: hec
    newName: hec
    newTag: local
  - name: hec-gym
    newName: hec-gym
    newTag: local

# Who may reach what (needs a network plugin that enforces NetworkPolicy). Everything else
# towards the hec pods is refused. Egress is left open (the actors and the learner dial
# the Services; DNS must work).
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: hec-default-deny-ingress
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/part-of: hec}
  policyTypes: [Ingress]
---
# The memory's gRPC port: the actors, the learner, and readers labelled
# hec.io/memory-client=true (`hec query`, the Python query client). The shared-memory
# actors in the memory's own pod use 127.0.0.1, which no policy filters.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: hec-memory-grpc
spec:
  podSelector:
    matchLabels: {app: hec-memory}
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels: {app.kubernetes.io/part-of: hec, app.kubernetes.io/component: actor}
        - podSelector:
            matchLabels: {app: hec-learner}
        - podSelector:
            matchLabels: {hec.io/memory-client: "true"}
      ports:
        - {protocol: TCP, port: 50051}
---
# The learner's parameters: the actors only (the gRPC actors, and the memory's pod, whose
# shared-memory sidecars subscribe over gRPC).
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: hec-learner-grpc
spec:
  podSelector:
    matchLabels: {app: hec-learner}
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels: {app.kubernetes.io/part-of: hec, app.kubernetes.io/component: actor}
        - podSelector:
            matchLabels: {app: hec-memory}
      ports:
        - {protocol: TCP, port: 50052}
---
# Metrics (plain HTTP, no secrets in them): any pod of this namespace and the namespace
# `monitoring` (where Prometheus usually runs; change the label to yours).
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: hec-metrics
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/part-of: hec}
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector: {}
        - namespaceSelector:
            matchLabels: {kubernetes.io/metadata.name: monitoring}
      ports:
        - {protocol: TCP, port: 9101}
        - {protocol: TCP, port: 9102}
        - {protocol: TCP, port: 9103}

# A cluster overlay: namespace hec under Pod Security "restricted", the image from your
# registry, more gRPC actors, the TLS certificate from cert-manager, and Prometheus Operator
# scraping and alerts. Needs the CRDs of cert-manager (Certificate) and of the Prometheus
# Operator (ServiceMonitor, PodMonitor, PrometheusRule); without them, drop those files from
# `resources` (docs/deploy.md says what to do instead).
#   kubectl apply -k deploy/k8s/overlays/cluster
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: hec
resources:
  - namespace.yaml
  - ../../base
  - certificate.yaml
  - monitoring.yaml
images:
  - name: hec
    newName: registry.example.com/hec
    newTag: "0.1.0"
  - name: hec-gym
    newName: registry.example.com/hec-gym
    newTag: "0.1.0"
replicas:
  - name: hec-actor-grpc
    count: 8

# Prometheus Operator: scrape the memory and the learner (and the memory pod's shared-memory
# actors) through their Services, the gRPC actors pod by pod, and alert on what loses data
# or stops training. Your Prometheus may select these by a label (often `release: <name>`):
# add it to each object's metadata.labels.
apiVersion: monitoring.coreos.com/v1
kind: ServiceMonitor
metadata:
  name: hec
spec:
  selector:
    matchLabels: {hec.io/metrics: "true"}
  endpoints:
    - {port: metrics, path: /metrics, interval: 15s}
    - {port: actor-metrics, path: /metrics, interval: 15s}
---
apiVersion: monitoring.coreos.com/v1
kind: PodMonitor
metadata:
  name: hec-actor-grpc
spec:
  selector:
    matchLabels: {app: hec-actor-grpc}
  podMetricsEndpoints:
    - {port: metrics, path: /metrics, interval: 15s}
---
apiVersion: monitoring.coreos.com/v1
kind: PrometheusRule
metadata:
  name: hec
spec:
  groups:
    - name: hec
      rules:
        - alert: HecMemoryDown
          expr: up{job="hec-memory", endpoint="metrics"} == 0 or absent(up{job="hec-memory", endpoint="metrics"})
          for: 2m
          labels: {severity: critical}
          annotations:
            summary: The memory server is not being scraped.
            description: No memory means no training; actors buffer 256 chunks each, then drop the oldest.
        - alert: HecLearnerDown
          expr: up{job="hec-learner", endpoint="metrics"} == 0 or absent(up{job="hec-learner", endpoint="metrics"})
          for: 5m
          labels: {severity: warning}
          annotations:
            summary: The learner is not being scraped.
        - alert: HecMemoryWriteFailed
          expr: max by (namespace, pod) (hec_memory_write_failed) == 1
          for: 0m
          labels: {severity: critical}
          annotations:
            summary: The memory server cannot write its data directory.
            description: Every insert gets UNAVAILABLE until the memory server is restarted with a working disk (docs/reliability.md).
        - alert: HecActorChunksDropped
          expr: sum by (namespace, pod) (increase(hec_actor_chunks_dropped_total[10m])) > 0
          for: 0m
          labels: {severity: warning}
          annotations:
            summary: Actors dropped chunks (their buffer filled while the memory was away).
        - alert: HecActorChunksRejected
          expr: sum by (namespace, pod) (increase(hec_actor_chunks_rejected_total[10m])) > 0
          for: 0m
          labels: {severity: warning}
          annotations:
            summary: The memory refused chunks (out of order, e.g. the rest of an episode a restarted memory never saw begin, or invalid); the actors dropped them.
        - alert: HecMemoryShmChunksRejected
          expr: sum by (namespace, pod) (increase(hec_memory_shm_rejected_total[10m])) > 0
          for: 0m
          labels: {severity: warning}
          annotations:
            summary: The memory refused chunks that came over shared memory.

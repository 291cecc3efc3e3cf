# Actors anywhere in the cluster, over gRPC: `kubectl scale deployment/hec-actor-grpc --replicas=N`.
# Each replica gets its actor id from the memory server when it connects.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: hec-actor-grpc
spec:
  replicas: 2
  selector:
    matchLabels: {app: hec-actor-grpc}
  template:
    metadata:
      labels:
        app: hec-actor-grpc
        app.kubernetes.io/name: hec-actor-grpc
        app.kubernetes.io/component: actor
        app.kubernetes.io/part-of: hec
        app.kubernetes.io/version: "0.1.0"
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9103"
        prometheus.io/path: /metrics
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        runAsNonRoot: true
        seccompProfile: {type: RuntimeDefault}
      # Spread over the nodes where it can (the actors are CPU-bound environment loops).
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels: {app: hec-actor-grpc}
      containers:
        - name: actor
          image: hec
          # One certificate names both servers, so no HEC_TLS_DOMAIN: each address's host
          # (hec-memory, hec-learner) is the name checked.
          args: ["actor", "--config", "/etc/hec/hec.toml", "--transport", "grpc",
                 "--memory", "https://hec-memory:50051", "--params", "https://hec-learner:50052",
                 "--envs", "2", "--metrics", "0.0.0.0:9103"]
          env:
            - {name: HEC_TOKEN_FILE, value: /etc/hec/secrets/write-token}
            - {name: HEC_TLS_CA, value: /etc/hec/tls/ca.crt}
          ports:
            - {name: metrics, containerPort: 9103}
          resources:
            requests: {cpu: 500m, memory: 256Mi}
            limits: {cpu: "1", memory: 512Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: config, mountPath: /etc/hec, readOnly: true}
            - {name: write-token, mountPath: /etc/hec/secrets, readOnly: true}
            - {name: tls-ca, mountPath: /etc/hec/tls, readOnly: true}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: config
          configMap: {name: hec-config}
        - name: write-token
          secret:
            secretName: hec-tokens
            defaultMode: 288  # 0440
            items:
              - {key: write-token, path: write-token}
        - name: tls-ca
          secret:
            secretName: hec-tls
            defaultMode: 288
            items:
              - {key: ca.crt, path: ca.crt}
        - name: tmp
          emptyDir: {sizeLimit: 64Mi}
---
# Voluntary disruptions (node drains, upgrades) take at most a quarter of the actors at once.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: hec-actor-grpc
spec:
  maxUnavailable: 25%
  selector:
    matchLabels: {app: hec-actor-grpc}

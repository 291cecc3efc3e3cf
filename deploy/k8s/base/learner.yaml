# The learner: one StatefulSet pod whose checkpoints live on a volume claim, so a rollout or a
# reschedule resumes from the newest checkpoint instead of from step 0. It reads batches from
# the memory and serves parameters (hec.v1.Params) to the actors.
apiVersion: v1
kind: Service
metadata:
  name: hec-learner
  labels:
    app.kubernetes.io/name: hec-learner
    app.kubernetes.io/component: learner
    hec.io/metrics: "true"
spec:
  selector: {app: hec-learner}
  ports:
    - {name: grpc, port: 50052, targetPort: 50052}
    - {name: metrics, port: 9102, targetPort: 9102}
---
apiVersion: v1
kind: Service
metadata:
  name: hec-learner-headless
  labels:
    app.kubernetes.io/name: hec-learner
    app.kubernetes.io/component: learner
spec:
  clusterIP: None
  publishNotReadyAddresses: true
  selector: {app: hec-learner}
  ports:
    - {name: grpc, port: 50052, targetPort: 50052}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: hec-learner
spec:
  serviceName: hec-learner-headless
  # One learner: it is the memory's only sampler.
  replicas: 1
  selector:
    matchLabels: {app: hec-learner}
  template:
    metadata:
      labels:
        app: hec-learner
        app.kubernetes.io/name: hec-learner
        app.kubernetes.io/component: learner
        app.kubernetes.io/part-of: hec
        app.kubernetes.io/version: "0.1.0"
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9102"
        prometheus.io/path: /metrics
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        runAsNonRoot: true
        seccompProfile: {type: RuntimeDefault}
      # Room for the final checkpoint at a clean stop.
      terminationGracePeriodSeconds: 60
      affinity:
        podAntiAffinity:
          preferredDuringSchedulingIgnoredDuringExecution:
            - weight: 100
              podAffinityTerm:
                labelSelector:
                  matchLabels: {app: hec-memory}
                topologyKey: kubernetes.io/hostname
      containers:
        - name: learner
          image: hec
          args: ["learner", "--config", "/etc/hec/hec.toml", "--memory", "https://hec-memory:50051",
                 "--listen", "0.0.0.0:50052", "--metrics", "0.0.0.0:9102",
                 "--checkpoint-dir", "/data/learner-checkpoints"]
          # Server (Params) and client (of the memory) at once: both tokens for its server,
          # the write token towards the memory; its certificate, and the CA for the memory's.
          env:
            - {name: HEC_TOKEN_FILE, value: /etc/hec/secrets/write-token}
            - {name: HEC_READ_TOKEN_FILE, value: /etc/hec/secrets/read-token}
            - {name: HEC_TLS_CERT, value: /etc/hec/tls/tls.crt}
            - {name: HEC_TLS_KEY, value: /etc/hec/tls/tls.key}
            - {name: HEC_TLS_CA, value: /etc/hec/tls/ca.crt}
            - {name: HEC_TLS_DOMAIN, value: hec-memory}
          ports:
            - {name: grpc, containerPort: 50052}
            - {name: metrics, containerPort: 9102}
          startupProbe:
            exec:
              command: ["/usr/local/bin/hec", "health", "--addr", "https://127.0.0.1:50052",
                        "--tls-ca", "/etc/hec/tls/ca.crt", "--tls-domain", "hec-learner"]
            periodSeconds: 5
            timeoutSeconds: 5
            failureThreshold: 60
          readinessProbe:
            exec:
              command: ["/usr/local/bin/hec", "health", "--addr", "https://127.0.0.1:50052",
                        "--tls-ca", "/etc/hec/tls/ca.crt", "--tls-domain", "hec-learner"]
            periodSeconds: 5
            timeoutSeconds: 5
            failureThreshold: 3
          livenessProbe:
            exec:
              command: ["/usr/local/bin/hec", "health", "--addr", "https://127.0.0.1:50052",
                        "--tls-ca", "/etc/hec/tls/ca.crt", "--tls-domain", "hec-learner"]
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: config, mountPath: /etc/hec, readOnly: true}
            - {name: tokens, mountPath: /etc/hec/secrets, readOnly: true}
            - {name: tls, mountPath: /etc/hec/tls, readOnly: true}
            - {name: tmp, mountPath: /tmp}
            - {name: checkpoints, mountPath: /data}
      volumes:
        - name: config
          configMap: {name: hec-config}
        - name: tokens
          secret:
            secretName: hec-tokens
            defaultMode: 288  # 0440
            items:
              - {key: write-token, path: write-token}
              - {key: read-token, path: read-token}
        - name: tls
          secret:
            secretName: hec-tls
            defaultMode: 288
            items:
              - {key: tls.crt, path: tls.crt}
              - {key: tls.key, path: tls.key}
              - {key: ca.crt, path: ca.crt}
        - name: tmp
          emptyDir: {sizeLimit: 64Mi}
  volumeClaimTemplates:
    - metadata:
        name: checkpoints
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests: {storage: 1Gi}

# The memory server: one StatefulSet pod with its data directory on a volume claim, and the
# shared-memory actors as sidecars in the same pod (they share its /dev/shm and /tmp/iceoryx2).
# Clients use the Service hec-memory; the headless Service gives each pod its own name
# (hec-memory-0.hec-memory-headless), which a sharded memory will address by ordinal.
#
# Sizing (docs/deploy.md): the windows and the memory limit follow from the table's shape in
# hec.toml. Recompute them after changing hec.toml:
#   hec config --config deploy/k8s/base/hec.toml --resources   # the JSON estimate
#   python3 deploy/k8s/check.py --sizing                       # the values to put below
# memory limit (= request) = recommended_bytes rounded up to a whole 64 MiB;
# startupProbe periodSeconds × failureThreshold >= recovery_seconds;
# terminationGracePeriodSeconds >= snapshot_seconds.
apiVersion: v1
kind: Service
metadata:
  name: hec-memory
  labels:
    app.kubernetes.io/name: hec-memory
    app.kubernetes.io/component: memory
    hec.io/metrics: "true"
spec:
  selector: {app: hec-memory}
  ports:
    - {name: grpc, port: 50051, targetPort: 50051}
    - {name: metrics, port: 9101, targetPort: 9101}
    # The shared-memory actors' metrics (the sidecars), scraped through the same Service.
    - {name: actor-metrics, port: 9103, targetPort: 9103}
---
apiVersion: v1
kind: Service
metadata:
  name: hec-memory-headless
  labels:
    app.kubernetes.io/name: hec-memory
    app.kubernetes.io/component: memory
spec:
  clusterIP: None
  publishNotReadyAddresses: true
  selector: {app: hec-memory}
  ports:
    - {name: grpc, port: 50051, targetPort: 50051}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: hec-memory
spec:
  serviceName: hec-memory-headless
  # One memory until it is sharded (docs/deploy.md).
  replicas: 1
  selector:
    matchLabels: {app: hec-memory}
  template:
    metadata:
      labels:
        app: hec-memory
        app.kubernetes.io/name: hec-memory
        app.kubernetes.io/component: memory
        app.kubernetes.io/part-of: hec
        app.kubernetes.io/version: "0.1.0"
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9101"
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
      # The final snapshot at a clean stop (after two seconds for the calls the rate limiter
      # holds) must fit in this window, or the next start replays the log instead.
      # (`hec config --resources`: snapshot_seconds 32 for this hec.toml.)
      terminationGracePeriodSeconds: 60
      affinity:
        podAntiAffinity:
          preferredDuringSchedulingIgnoredDuringExecution:
            - weight: 100
              podAffinityTerm:
                labelSelector:
                  matchLabels: {app: hec-learner}
                topologyKey: kubernetes.io/hostname
      containers:
        - name: memory
          image: hec
          # --shm-clients: iceoryx2 clients that may connect, one per environment of every
          # shared-memory actor (the sidecars' --envs summed, here 2), with room for more.
          args: ["memory-server", "--config", "/etc/hec/hec.toml", "--listen", "0.0.0.0:50051",
                 "--metrics", "0.0.0.0:9101", "--shm", "--shm-clients", "16",
                 "--data-dir", "/data/memory"]
          env:
            - {name: HEC_TOKEN_FILE, value: /etc/hec/secrets/write-token}
            - {name: HEC_READ_TOKEN_FILE, value: /etc/hec/secrets/read-token}
            - {name: HEC_TLS_CERT, value: /etc/hec/tls/tls.crt}
            - {name: HEC_TLS_KEY, value: /etc/hec/tls/tls.key}
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9101}
          # The kubelet's gRPC probes cannot speak TLS: `hec health` asks the health service.
          # Recovery (snapshot load and log replay) may take up to 5 s × 24 = 2 min (`hec config
          # --resources` bounds it at 82 s for this hec.toml); the liveness and readiness
          # probes start only once this one has passed.
          startupProbe:
            exec:
              command: ["/usr/local/bin/hec", "health", "--addr", "https://127.0.0.1:50051",
                        "--tls-ca", "/etc/hec/tls/ca.crt", "--tls-domain", "hec-memory"]
            periodSeconds: 5
            timeoutSeconds: 5
            failureThreshold: 24
          readinessProbe:
            exec:
              command: ["/usr/local/bin/hec", "health", "--addr", "https://127.0.0.1:50051",
                        "--tls-ca", "/etc/hec/tls/ca.crt", "--tls-domain", "hec-memory"]
            periodSeconds: 5
            timeoutSeconds: 5
            failureThreshold: 3
          livenessProbe:
            exec:
              command: ["/usr/local/bin/hec", "health", "--addr", "https://127.0.0.1:50051",
                        "--tls-ca", "/etc/hec/tls/ca.crt", "--tls-domain", "hec-memory"]
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          # Guaranteed QoS (requests == limits for every container of the pod): the memory
          # is the last thing a node under pressure should evict. See the sizing note above.
          resources:
            requests: {cpu: "2", memory: 384Mi}
            limits: {cpu: "2", memory: 384Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: config, mountPath: /etc/hec, readOnly: true}
            - {name: tokens, mountPath: /etc/hec/secrets, readOnly: true}
            - {name: tls, mountPath: /etc/hec/tls, readOnly: true}
            - {name: shm, mountPath: /dev/shm}
            - {name: iceoryx2, mountPath: /tmp/iceoryx2}
            - {name: tmp, mountPath: /tmp}
            - {name: snapshots, mountPath: /data}
        # Actors on the memory's host talk to it over iceoryx2 shared memory. They take their
        # actor id from the memory over gRPC (same pod: 127.0.0.1) and their parameters from
        # the learner's Service over gRPC (the learner runs elsewhere). HEC_TLS_DOMAIN: the
        # certificate does not name 127.0.0.1; hec-memory is in it, and so in the learner's
        # certificate too (both serve the one certificate hec-tls).
        - name: actor-shm
          image: hec
          args: ["actor", "--config", "/etc/hec/hec.toml", "--transport", "shm",
                 "--memory", "https://127.0.0.1:50051", "--params", "https://hec-learner:50052",
                 "--envs", "2", "--metrics", "0.0.0.0:9103"]
          env:
            - {name: HEC_TOKEN_FILE, value: /etc/hec/secrets/write-token}
            - {name: HEC_TLS_CA, value: /etc/hec/tls/ca.crt}
            - {name: HEC_TLS_DOMAIN, value: hec-memory}
          ports:
            # Not `metrics`: port names are the pod's, and the memory has that one.
            - {name: actor-metrics, containerPort: 9103}
          resources:
            requests: {cpu: "1", memory: 512Mi}
            limits: {cpu: "1", memory: 512Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: config, mountPath: /etc/hec, readOnly: true}
            - {name: write-token, mountPath: /etc/hec/secrets, readOnly: true}
            - {name: tls-ca, mountPath: /etc/hec/tls, readOnly: true}
            - {name: shm, mountPath: /dev/shm}
            - {name: iceoryx2, mountPath: /tmp/iceoryx2}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: config
          configMap: {name: hec-config}
        # Created by you (docs/deploy.md): the write and the read-only token; the servers
        # read both, clients only the write token.
        - name: tokens
          secret:
            secretName: hec-tokens
            defaultMode: 288  # 0440: the user and group 10001 (fsGroup)
            items:
              - {key: write-token, path: write-token}
              - {key: read-token, path: read-token}
        - name: write-token
          secret:
            secretName: hec-tokens
            defaultMode: 288
            items:
              - {key: write-token, path: write-token}
        # Created by cert-manager (overlays/cluster/certificate.yaml) or by you: the servers
        # read the certificate and key, clients only the CA.
        - name: tls
          secret:
            secretName: hec-tls
            defaultMode: 288
            items:
              - {key: tls.crt, path: tls.crt}
              - {key: tls.key, path: tls.key}
              - {key: ca.crt, path: ca.crt}
        - name: tls-ca
          secret:
            secretName: hec-tls
            defaultMode: 288
            items:
              - {key: ca.crt, path: ca.crt}
        - name: shm
          emptyDir: {medium: Memory, sizeLimit: 1Gi}
        - name: iceoryx2
          emptyDir: {medium: Memory, sizeLimit: 64Mi}
        - name: tmp
          emptyDir: {sizeLimit: 64Mi}
  volumeClaimTemplates:
    - metadata:
        name: snapshots
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests: {storage: 10Gi}

# Python actors for a Gymnasium environment (image hec-gym: deploy/Dockerfile.gym), over gRPC.
# None run by default: the base trains Four Rooms. To train a Gymnasium environment on the
# cluster, put its [env] section in hec.toml (`hec-gym spec CartPole-v1` prints it), set
# HEC_GYM_ENV below to the same id, and scale: the memory server and the learner take the
# environment's shape from the ConfigMap, the Rust actors cannot act in it.
#   kubectl -n hec scale deployment/hec-actor-grpc --replicas=0
#   kubectl -n hec scale deployment/hec-actor-gym --replicas=8
# Each replica gets its actor id from the memory server when it connects (docs/deploy.md).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: hec-actor-gym
spec:
  replicas: 0
  selector:
    matchLabels: {app: hec-actor-gym}
  template:
    metadata:
      labels:
        app: hec-actor-gym
        app.kubernetes.io/name: hec-actor-gym
        app.kubernetes.io/component: actor
        app.kubernetes.io/part-of: hec
        app.kubernetes.io/version: "0.1.0"
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        runAsNonRoot: true
        seccompProfile: {type: RuntimeDefault}
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels: {app: hec-actor-gym}
      containers:
        - name: actor
          image: hec-gym
          # --resolve: the ConfigMap's hec.toml as written, resolved by `hec config` (the
          # image carries the hec binary). Episodes: until stopped.
          args: ["actor", "--env", "$(HEC_GYM_ENV)", "--config", "/etc/hec/hec.toml", "--resolve",
                 "--memory", "hec-memory:50051", "--params", "hec-learner:50052",
                 "--episodes", "1000000000", "--wait-params-s", "60"]
          env:
            - {name: HEC_GYM_ENV, value: CartPole-v1}
            - {name: HEC_TOKEN_FILE, value: /etc/hec/secrets/write-token}
            - {name: HEC_TLS_CA, value: /etc/hec/tls/ca.crt}
          resources:
            requests: {cpu: 500m, memory: 512Mi}
            limits: {cpu: "1", memory: 1Gi}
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

# Actors anywhere in the cluster, over gRPC: `kubectl scale deployment/hec-actor-grpc --replicas=N`.
# Each replica draws its own actor id.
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
      labels: {app: hec-actor-grpc}
    spec:
      securityContext: {runAsUser: 10001, runAsGroup: 10001, runAsNonRoot: true}
      containers:
        - name: actor
          image: hec
          args: ["actor", "--config", "/etc/hec/hec.toml", "--transport", "grpc",
                 "--memory", "http://hec-memory:50051", "--params", "http://hec-learner:50052",
                 "--envs", "2"]
          resources:
            requests: {cpu: 500m, memory: 256Mi}
            limits: {cpu: "1", memory: 512Mi}
          volumeMounts:
            - {name: config, mountPath: /etc/hec}
      volumes:
        - name: config
          configMap: {name: hec-config}

apiVersion: v1
kind: Service
metadata:
  name: hec-learner
spec:
  selector: {app: hec-learner}
  ports:
    - {name: grpc, port: 50052, targetPort: 50052}
    - {name: metrics, port: 9102, targetPort: 9102}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: hec-learner
spec:
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app: hec-learner}
  template:
    metadata:
      labels: {app: hec-learner}
    spec:
      securityContext: {runAsUser: 10001, runAsGroup: 10001, runAsNonRoot: true}
      containers:
        - name: learner
          image: hec
          args: ["learner", "--config", "/etc/hec/hec.toml", "--memory", "http://hec-memory:50051",
                 "--listen", "0.0.0.0:50052", "--metrics", "0.0.0.0:9102",
                 "--checkpoint-dir", "/data/learner-checkpoints"]
          ports:
            - {name: grpc, containerPort: 50052}
            - {name: metrics, containerPort: 9102}
          readinessProbe: {grpc: {port: 50052}, periodSeconds: 2, failureThreshold: 3}
          livenessProbe: {grpc: {port: 50052}, initialDelaySeconds: 5, periodSeconds: 10}
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          volumeMounts:
            - {name: config, mountPath: /etc/hec}
            - {name: checkpoints, mountPath: /data}
      volumes:
        - name: config
          configMap: {name: hec-config}
        # Survives container restarts in the pod; for rescheduling onto another node, replace
        # it with a PersistentVolumeClaim in an overlay.
        - name: checkpoints
          emptyDir: {}

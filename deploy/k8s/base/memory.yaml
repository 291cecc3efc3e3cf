apiVersion: v1
kind: Service
metadata:
  name: hec-memory
spec:
  selector: {app: hec-memory}
  ports:
    - {name: grpc, port: 50051, targetPort: 50051}
    - {name: metrics, port: 9101, targetPort: 9101}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: hec-memory
spec:
  serviceName: hec-memory
  replicas: 1
  selector:
    matchLabels: {app: hec-memory}
  template:
    metadata:
      labels: {app: hec-memory}
    spec:
      securityContext: {runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001, runAsNonRoot: true}
      containers:
        - name: memory
          image: hec
          args: ["memory-server", "--config", "/etc/hec/hec.toml", "--listen", "0.0.0.0:50051",
                 "--metrics", "0.0.0.0:9101", "--shm", "--data-dir", "/data/memory"]
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9101}
          readinessProbe: {grpc: {port: 50051}, periodSeconds: 2, failureThreshold: 3}
          livenessProbe: {grpc: {port: 50051}, initialDelaySeconds: 5, periodSeconds: 10}
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {cpu: "2", memory: 4Gi}
          volumeMounts:
            - {name: config, mountPath: /etc/hec}
            - {name: shm, mountPath: /dev/shm}
            - {name: iceoryx2, mountPath: /tmp/iceoryx2}
            - {name: snapshots, mountPath: /data}
        # Actors on the memory's host talk to it over iceoryx2 shared memory: sidecars sharing
        # the pod's /dev/shm and /tmp/iceoryx2; their parameters come from the learner's
        # Service over gRPC (the learner runs elsewhere).
        - name: actor-shm
          image: hec
          args: ["actor", "--config", "/etc/hec/hec.toml", "--transport", "shm",
                 "--params", "http://hec-learner:50052", "--envs", "2"]
          resources:
            requests: {cpu: 500m, memory: 256Mi}
            limits: {cpu: "1", memory: 512Mi}
          volumeMounts:
            - {name: config, mountPath: /etc/hec}
            - {name: shm, mountPath: /dev/shm}
            - {name: iceoryx2, mountPath: /tmp/iceoryx2}
      volumes:
        - name: config
          configMap: {name: hec-config}
        - name: shm
          emptyDir: {medium: Memory, sizeLimit: 1Gi}
        - name: iceoryx2
          emptyDir: {medium: Memory, sizeLimit: 64Mi}
  volumeClaimTemplates:
    - metadata:
        name: snapshots
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests: {storage: 10Gi}

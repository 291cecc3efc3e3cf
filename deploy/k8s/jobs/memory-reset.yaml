# Archives the memory's data directory before a change of the memory's shape (capacity,
# dimensions, K, γ, floor in hec.toml), which a memory server refuses to recover from a
# directory written with another shape. Not part of the base: run it by hand, with the
# memory StatefulSet scaled to 0 (the command refuses while a server holds the directory).
# `hec memory-reset` renames /data/memory to /data/memory.archived-<unix seconds>; nothing is
# deleted. The procedure is in docs/deploy.md ("Changing the memory's shape"):
#   kubectl -n hec scale statefulset/hec-memory --replicas=0
#   kubectl -n hec create -f deploy/k8s/jobs/memory-reset.yaml
#   kubectl -n hec wait --for=condition=complete job/hec-memory-reset --timeout=5m
# The image: the overlay's (set yours in both places).
apiVersion: batch/v1
kind: Job
metadata:
  name: hec-memory-reset
  labels:
    app.kubernetes.io/name: hec-memory-reset
    app.kubernetes.io/component: memory
    app.kubernetes.io/part-of: hec
    app.kubernetes.io/version: "0.1.0"
spec:
  backoffLimit: 0
  ttlSecondsAfterFinished: 86400
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hec-memory-reset
        app.kubernetes.io/component: memory
        app.kubernetes.io/part-of: hec
        app.kubernetes.io/version: "0.1.0"
    spec:
      restartPolicy: Never
      automountServiceAccountToken: false
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        runAsNonRoot: true
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: memory-reset
          image: registry.example.com/hec:0.1.0
          command: ["/usr/local/bin/hec", "memory-reset", "--data-dir", "/data/memory"]
          resources:
            requests: {cpu: 100m, memory: 64Mi}
            limits: {cpu: 500m, memory: 128Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: snapshots, mountPath: /data}
            - {name: tmp, mountPath: /tmp}
      volumes:
        # The memory StatefulSet's claim: volumeClaimTemplate `snapshots` of hec-memory, pod 0.
        - name: snapshots
          persistentVolumeClaim: {claimName: snapshots-hec-memory-0}
        - name: tmp
          emptyDir: {sizeLimit: 16Mi}

# Pod Security "restricted": every hec pod runs non-root, without privilege escalation or
# capabilities, with the runtime's seccomp profile; the API server refuses any other pod here.
apiVersion: v1
kind: Namespace
metadata:
  name: hec
  labels:
    pod-security.kubernetes.io/enforce: restricted
    pod-security.kubernetes.io/enforce-version: latest
    pod-security.kubernetes.io/audit: restricted
    pod-security.kubernetes.io/warn: restricted

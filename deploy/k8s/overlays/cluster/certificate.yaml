# The servers' certificate, from cert-manager, into the Secret hec-tls (tls.crt, tls.key,
# ca.crt) that the memory and the learner serve and every client checks against. One
# certificate names both servers: an actor dials both with one TLS setting. The names are
# the Services' (short, namespaced, fully qualified) and the StatefulSets' per-pod names
# through the headless Services (a sharded memory will be dialled by ordinal).
# issuerRef: a placeholder, an Issuer `hec-ca` in this namespace whose CA signs this (it
# must put ca.crt into the Secret: a CA or self-signed issuer does; docs/deploy.md sets one
# up). Change it to your Issuer or ClusterIssuer.
apiVersion: cert-manager.io/v1
kind: Certificate
metadata:
  name: hec-tls
spec:
  secretName: hec-tls
  issuerRef:
    name: hec-ca
    kind: Issuer
    group: cert-manager.io
  duration: 2160h     # 90 days
  renewBefore: 360h   # 15 days; the servers read it at start: restart them after renewal
  privateKey:
    algorithm: ECDSA
    size: 256
    rotationPolicy: Always
  usages: [server auth, digital signature]
  dnsNames:
    - hec-memory
    - hec-memory.hec.svc
    - hec-memory.hec.svc.cluster.local
    - hec-memory-0.hec-memory-headless
    - hec-memory-0.hec-memory-headless.hec.svc
    - hec-memory-0.hec-memory-headless.hec.svc.cluster.local
    - "*.hec-memory-headless.hec.svc"
    - "*.hec-memory-headless.hec.svc.cluster.local"
    - hec-learner
    - hec-learner.hec.svc
    - hec-learner.hec.svc.cluster.local
    - hec-learner-0.hec-learner-headless
    - hec-learner-0.hec-learner-headless.hec.svc
    - hec-learner-0.hec-learner-headless.hec.svc.cluster.local

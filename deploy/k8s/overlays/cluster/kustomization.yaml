# A cluster overlay: the image from your registry, more gRPC actors.
#   kubectl apply -k deploy/k8s/overlays/cluster
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: hec
resources:
  - namespace.yaml
  - ../../base
images:
  - name: hec
    newName: registry.example.com/hec
    newTag: "0.1.0"
replicas:
  - name: hec-actor-grpc
    count: 8

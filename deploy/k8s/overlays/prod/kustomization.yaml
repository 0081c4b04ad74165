# Production: namespace spac, TLS on every gRPC connection, 8-32 workers, pinned image.
# Create beforehand (never committed):
#   kubectl create namespace spac
#   kubectl -n spac create secret generic spac-tokens \
#     --from-file=worker-token=./worker-token --from-file=admin-token=./admin-token
#   kubectl -n spac create secret generic spac-tls \
#     --from-file=tls.crt --from-file=tls.key --from-file=ca.crt   # or a cert-manager Certificate
#   kubectl apply -k deploy/k8s/overlays/prod
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: spac
resources:
  - ../../base
components:
  - ../../components/tls
images:
  # Pin a released tag (better: also a digest, `digest: sha256:...`); never `latest`.
  - name: spac
    newName: registry.example.com/spac/spac
    newTag: "0.1.0"
replicas:
  - name: spac-worker
    count: 8
patches:
  - path: resources.yaml
  - target:
      kind: HorizontalPodAutoscaler
      name: spac-worker
    patch: |-
      - op: replace
        path: /spec/minReplicas
        value: 8
      - op: replace
        path: /spec/maxReplicas
        value: 32

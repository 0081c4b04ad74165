# Development: namespace spac-dev, 2 small workers, locally built image, example tokens.
#   kubectl create namespace spac-dev
#   kubectl apply -k deploy/k8s/overlays/dev
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: spac-dev
resources:
  - ../../base
images:
  - name: spac
    newName: spac
    newTag: dev
secretGenerator:
  # PLACEHOLDER TOKENS FOR A THROWAWAY DEV CLUSTER ONLY. They are public (committed to git):
  # never use this overlay's Secret anywhere reachable. prod expects a pre-created Secret.
  - name: spac-tokens
    literals:
      - worker-token=dev-worker-token-CHANGE-ME
      - admin-token=dev-admin-token-CHANGE-ME
replicas:
  - name: spac-worker
    count: 2
patches:
  - path: resources.yaml
  - target:
      kind: HorizontalPodAutoscaler
      name: spac-worker
    patch: |-
      - op: replace
        path: /spec/minReplicas
        value: 2
      - op: replace
        path: /spec/maxReplicas
        value: 3

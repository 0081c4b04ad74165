# An outside environment as a sidecar: every worker pod and the learner pod run the
# spac-env-server image next to spac, and spac plays `grpc://127.0.0.1:50070` (the pod's own
# loopback: no Service, no NetworkPolicy rule). The learner asks its sidecar for the spec (its
# networks' sizes) and evaluates through it; each worker steps its own. The image is
# deploy/docker/Dockerfile.env-server; the environment is the sidecar's args (env-server.yaml).
# A run is named after the environment, not the address, so every pod plays the same game.
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
patches:
  - path: env-server.yaml
    target:
      kind: Deployment
      name: spac-worker
  - path: env-server.yaml
    target:
      kind: StatefulSet
      name: spac-learner

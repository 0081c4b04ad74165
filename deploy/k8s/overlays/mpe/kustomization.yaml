# The dev overlay training MPE's simple_push (the paper's Adversarial-Push) through an environment
# sidecar in every worker and learner pod (components/env-sidecar):
#   docker build -f deploy/docker/Dockerfile -t spac:dev .
#   docker build -f deploy/docker/Dockerfile.env-server -t spac-env-server:dev .
#   kubectl create namespace spac-dev
#   kubectl apply -k deploy/k8s/overlays/mpe
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../dev
components:
  - ../../components/env-sidecar
images:
  - name: spac-env-server
    newName: spac-env-server
    newTag: dev

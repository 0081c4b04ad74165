# spac on Kubernetes: league (StatefulSet + PVC), learner (StatefulSet + PVC), workers
# (Deployment + HPA). Not applied directly: use overlays/dev or overlays/prod, which provide the
# image tag and the `spac-tokens` Secret (keys worker-token and admin-token).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - league.yaml
  - learner.yaml
  - worker.yaml
  - networkpolicy.yaml
configMapGenerator:
  # One TOML per role, mounted at /etc/spac/<role>.toml; the name gets a content hash, so editing a
  # file rolls the pods that read it.
  - name: spac-config
    files:
      - config/league.toml
      - config/learner.toml
      - config/worker.toml
labels:
  - pairs:
      app.kubernetes.io/part-of: spac
    includeSelectors: false
    includeTemplates: true

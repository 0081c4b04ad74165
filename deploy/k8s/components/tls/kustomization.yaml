# Optional TLS for every gRPC connection (the health port stays plaintext for the probes).
# Needs a Secret `spac-tls` (type kubernetes.io/tls, e.g. from cert-manager) with tls.crt, tls.key
# and ca.crt; the certificate must carry the DNS names clients dial: spac-league and spac-learner
# (clients verify the host of the address unless --tls-domain is given).
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
patches:
  - path: servers.yaml
    target:
      kind: StatefulSet
      name: spac-(league|learner)
  - path: clients.yaml
    target:
      kind: StatefulSet
      name: spac-learner
  - path: clients.yaml
    target:
      kind: Deployment
      name: spac-worker
  - path: volume.yaml
    target:
      group: apps
      labelSelector: app.kubernetes.io/name=spac

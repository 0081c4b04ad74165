# Ingress only from spac's own pods: workers reach the learner; workers and the learner reach the
# league. The plaintext health port (8081) is open to any source so kubelet gRPC probes work on CNIs
# that do apply NetworkPolicy to node traffic. The metrics port (9090) of every spac pod, workers
# included, is open to any pod in the namespace named `monitoring` (the label
# kubernetes.io/metadata.name, which Kubernetes >= 1.22 sets on every namespace); a Prometheus
# elsewhere needs this selector changed (an overlay patch). `kubectl port-forward` enters the pod's
# own network namespace and is not subject to these rules.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: spac-league
  labels:
    app.kubernetes.io/name: spac
    app.kubernetes.io/component: league
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: spac
      app.kubernetes.io/component: league
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - podSelector:
            matchExpressions:
              - key: app.kubernetes.io/name
                operator: In
                values: ["spac"]
              - key: app.kubernetes.io/component
                operator: In
                values: ["worker", "learner"]
      ports:
        - port: 50050
          protocol: TCP
    - ports:
        - port: 8081
          protocol: TCP
    - from:
        - namespaceSelector:
            matchLabels:
              kubernetes.io/metadata.name: monitoring
      ports:
        - port: 9090
          protocol: TCP
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: spac-learner
  labels:
    app.kubernetes.io/name: spac
    app.kubernetes.io/component: learner
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: spac
      app.kubernetes.io/component: learner
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/name: spac
              app.kubernetes.io/component: worker
      ports:
        - port: 50051
          protocol: TCP
    - ports:
        - port: 8081
          protocol: TCP
    - from:
        - namespaceSelector:
            matchLabels:
              kubernetes.io/metadata.name: monitoring
      ports:
        - port: 9090
          protocol: TCP
---
# Workers serve only health (8081, probes) and metrics (9090, monitoring): nothing else reaches them.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: spac-worker
  labels:
    app.kubernetes.io/name: spac
    app.kubernetes.io/component: worker
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: spac
      app.kubernetes.io/component: worker
  policyTypes: ["Ingress"]
  ingress:
    - ports:
        - port: 8081
          protocol: TCP
    - from:
        - namespaceSelector:
            matchLabels:
              kubernetes.io/metadata.name: monitoring
      ports:
        - port: 9090
          protocol: TCP

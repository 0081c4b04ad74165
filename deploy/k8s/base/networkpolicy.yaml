# Ingress only from spac's own pods: workers reach the learner; workers and the learner reach the
# league. The plaintext health port (8081) is open to any source so kubelet gRPC probes work on CNIs
# that do apply NetworkPolicy to node traffic. `kubectl port-forward` enters the pod's own network
# namespace and is not subject to these rules.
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
---
# Workers serve nothing: no ingress at all.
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

# Small requests so the whole run fits on a laptop cluster (kind, minikube, k3d).
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: spac-learner
spec:
  template:
    spec:
      containers:
        - name: learner
          env:
            - name: SPAC_LOG
              value: info,spac_learner=debug
          resources:
            requests:
              cpu: 250m
              memory: 256Mi
            limits:
              cpu: "1"
              memory: 1Gi
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: spac-league
spec:
  template:
    spec:
      containers:
        - name: league
          resources:
            requests:
              cpu: 50m
              memory: 64Mi
            limits:
              cpu: 500m
              memory: 256Mi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: spac-worker
spec:
  template:
    spec:
      containers:
        - name: worker
          resources:
            requests:
              cpu: 100m
              memory: 64Mi
            limits:
              cpu: 500m
              memory: 256Mi

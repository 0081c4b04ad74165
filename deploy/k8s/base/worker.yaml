# Rollout workers: stateless clients of the learner (transitions) and the league (match results),
# holding only the worker token. Scale freely (kubectl scale, or the HPA below).
#
# Workers serve no port, so there is no gRPC probe to point at: a worker that cannot reach the
# learner for give_up_ms (worker.toml) exits non-zero and the kubelet restarts it, which is the
# liveness signal. policy.py accepts this one exception (component=worker, no ports).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: spac-worker
  labels:
    app.kubernetes.io/name: spac
    app.kubernetes.io/component: worker
spec:
  replicas: 2
  revisionHistoryLimit: 3
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 25%
      maxSurge: 25%
  selector:
    matchLabels:
      app.kubernetes.io/name: spac
      app.kubernetes.io/component: worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: spac
        app.kubernetes.io/component: worker
    spec:
      automountServiceAccountToken: false
      enableServiceLinks: false
      # SIGTERM: the worker stops stepping and waits flush_ms for in-flight acknowledgements.
      terminationGracePeriodSeconds: 15
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: worker
          image: spac
          imagePullPolicy: IfNotPresent
          args:
            - worker
            - --config=/etc/spac/worker.toml
            - --learner=spac-learner:50051
            - --league=spac-league:50050
            - --worker-token-file=/var/run/spac/tokens/worker-token
          env:
            - name: SPAC_LOG
              value: info
          resources:
            requests:
              cpu: 500m
              memory: 128Mi
            limits:
              cpu: "1"
              memory: 512Mi
          securityContext:
            runAsNonRoot: true
            runAsUser: 65532
            runAsGroup: 65532
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
            privileged: false
            capabilities:
              drop: ["ALL"]
            seccompProfile:
              type: RuntimeDefault
          volumeMounts:
            - name: config
              mountPath: /etc/spac
              readOnly: true
            - name: tokens
              mountPath: /var/run/spac/tokens
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: config
          configMap:
            name: spac-config
            items:
              - key: worker.toml
                path: worker.toml
        # Only the worker token: a worker never holds the admin token.
        - name: tokens
          secret:
            secretName: spac-tokens
            defaultMode: 0440
            items:
              - key: worker-token
                path: worker-token
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
---
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: spac-worker
  labels:
    app.kubernetes.io/name: spac
    app.kubernetes.io/component: worker
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: spac-worker
  minReplicas: 2
  maxReplicas: 8
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 80
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300

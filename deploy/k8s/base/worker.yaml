# Rollout workers: stateless clients of the learner (transitions) and the league (match results),
# holding only the worker token. Scale freely (kubectl scale, or the HPA below).
#
# Workers serve plaintext gRPC health on 8081 (liveness "": SERVING while the worker runs;
# readiness "spac.worker": SERVING while it streams to the learner) and Prometheus
# metrics on 9090; nothing else. A worker that cannot
# reach the learner for give_up_ms (worker.toml) still exits non-zero and is restarted.
# SPAC_WORKER_ID is the pod name: distinct per pod and kept across container restarts, and
# worker.toml's seed_per_worker mixes it into the seed, so replicas play different games.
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
      # Prometheus' conventional pod annotations (honoured by the common `kubernetes-pods` scrape
      # job, not by Prometheus itself): GET http://<pod-ip>:9090/metrics.
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9090"
        prometheus.io/path: /metrics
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
            - --health-addr=0.0.0.0:8081
            - --metrics-addr=0.0.0.0:9090
            - --worker-token-file=/var/run/spac/tokens/worker-token
          env:
            - name: SPAC_WORKER_ID
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
            - name: SPAC_LOG
              value: info
            # One JSON object per line, with role, run and worker fields.
            - name: SPAC_LOG_FORMAT
              value: json
          ports:
            - name: health
              containerPort: 8081
              protocol: TCP
            - name: metrics
              containerPort: 9090
              protocol: TCP
          # Ready while a transition stream to the learner is open (health service spac.worker);
          # alive while the process runs (the server-wide status).
          readinessProbe:
            grpc:
              port: 8081
              service: spac.worker
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 8081
            initialDelaySeconds: 5
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 6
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

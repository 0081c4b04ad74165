# Learner: trains one run, checkpoints to a PVC and publishes policies to the league with the
# admin token. One replica only (one learner per run): never scale this StatefulSet.
# Headless Service: workers resolve the pod itself (spac-learner-0.spac-learner) and keep one
# long-lived HTTP/2 connection, which a ClusterIP would only hide.
apiVersion: v1
kind: Service
metadata:
  name: spac-learner
  labels:
    app.kubernetes.io/name: spac
    app.kubernetes.io/component: learner
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: spac
    app.kubernetes.io/component: learner
  ports:
    - name: grpc
      port: 50051
      targetPort: 50051
      protocol: TCP
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: spac-learner
  labels:
    app.kubernetes.io/name: spac
    app.kubernetes.io/component: learner
spec:
  replicas: 1
  serviceName: spac-learner
  podManagementPolicy: OrderedReady
  updateStrategy:
    type: RollingUpdate
  selector:
    matchLabels:
      app.kubernetes.io/name: spac
      app.kubernetes.io/component: learner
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
        app.kubernetes.io/component: learner
    spec:
      automountServiceAccountToken: false
      enableServiceLinks: false
      # SIGTERM makes the learner drain, write its final checkpoint and exit; give it time.
      terminationGracePeriodSeconds: 120
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        fsGroup: 65532
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: learner
          image: spac
          imagePullPolicy: IfNotPresent
          args:
            - learner
            - --config=/etc/spac/learner.toml
            - --addr=0.0.0.0:50051
            - --health-addr=0.0.0.0:8081
            - --metrics-addr=0.0.0.0:9090
            - --league=spac-league:50050
            - --checkpoint-dir=/data/checkpoints
            - --resume
            - --worker-token-file=/var/run/spac/tokens/worker-token
            - --admin-token-file=/var/run/spac/tokens/admin-token
          env:
            - name: SPAC_LOG
              value: info
            # One JSON object per line, with role, run and worker fields.
            - name: SPAC_LOG_FORMAT
              value: json
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: health
              containerPort: 8081
              protocol: TCP
            - name: metrics
              containerPort: 9090
              protocol: TCP
          # Loading the newest checkpoint (and reaching the league) may take minutes:
          # 5 s x 72 = 360 s before the kubelet gives up; liveness starts only afterwards.
          startupProbe:
            grpc:
              port: 8081
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 72
          readinessProbe:
            grpc:
              port: 8081
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 8081
            periodSeconds: 15
            timeoutSeconds: 5
            failureThreshold: 8
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 4Gi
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
            - name: checkpoints
              mountPath: /data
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
              - key: learner.toml
                path: learner.toml
        - name: tokens
          secret:
            secretName: spac-tokens
            defaultMode: 0440
            items:
              - key: worker-token
                path: worker-token
              - key: admin-token
                path: admin-token
        - name: tmp
          emptyDir:
            sizeLimit: 256Mi
  volumeClaimTemplates:
    - metadata:
        name: checkpoints
        labels:
          app.kubernetes.io/name: spac
          app.kubernetes.io/component: learner
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 5Gi

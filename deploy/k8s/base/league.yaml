# League: Elo ratings, snapshots and replacements in one SQLite database on a PVC.
# One replica only (SQLite, single writer): never scale this StatefulSet.
apiVersion: v1
kind: Service
metadata:
  name: spac-league
  labels:
    app.kubernetes.io/name: spac
    app.kubernetes.io/component: league
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: spac
    app.kubernetes.io/component: league
  ports:
    - name: grpc
      port: 50050
      targetPort: 50050
      protocol: TCP
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: spac-league
  labels:
    app.kubernetes.io/name: spac
    app.kubernetes.io/component: league
spec:
  replicas: 1
  serviceName: spac-league
  podManagementPolicy: OrderedReady
  updateStrategy:
    type: RollingUpdate
  selector:
    matchLabels:
      app.kubernetes.io/name: spac
      app.kubernetes.io/component: league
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
        app.kubernetes.io/component: league
    spec:
      automountServiceAccountToken: false
      enableServiceLinks: false
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        fsGroup: 65532
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: league
          image: spac
          imagePullPolicy: IfNotPresent
          args:
            - league
            - --config=/etc/spac/league.toml
            - --addr=0.0.0.0:50050
            - --health-addr=0.0.0.0:8081
            - --metrics-addr=0.0.0.0:9090
            - --db=/data/league.db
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
              containerPort: 50050
              protocol: TCP
            - name: health
              containerPort: 8081
              protocol: TCP
            - name: metrics
              containerPort: 9090
              protocol: TCP
          startupProbe:
            grpc:
              port: 8081
            periodSeconds: 2
            failureThreshold: 60
          readinessProbe:
            grpc:
              port: 8081
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 8081
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 6
          resources:
            requests:
              cpu: 100m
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
            - name: data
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
              - key: league.toml
                path: league.toml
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
            sizeLimit: 64Mi
  volumeClaimTemplates:
    - metadata:
        name: data
        labels:
          app.kubernetes.io/name: spac
          app.kubernetes.io/component: league
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 1Gi

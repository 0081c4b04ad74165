# The sidecar container and the game spac plays through it (a JSON patch of the pod template).
# It serves only the pod's loopback; a TCP probe on its port tells whether it is up (spac's
# workers also reconnect with backoff, and exit to be restarted when it stays away).
- op: add
  path: /spec/template/spec/containers/0/args/-
  value: --game=grpc://127.0.0.1:50070
- op: add
  path: /spec/template/spec/containers/-
  value:
    name: env-server
    image: spac-env-server
    imagePullPolicy: IfNotPresent
    args:
      - serve
      - mpe2.simple_push_v3:parallel_env
      - --kwargs
      - continuous_actions=true
      - --sides
      - adversary_0:agent_0
      - --addr
      - 127.0.0.1:50070
    env:
      # MPE imports pygame, which writes its cache under $HOME: the writable /tmp.
      - name: HOME
        value: /tmp
    startupProbe:
      tcpSocket:
        port: 50070
      periodSeconds: 2
      failureThreshold: 30
    livenessProbe:
      tcpSocket:
        port: 50070
      periodSeconds: 10
      timeoutSeconds: 3
      failureThreshold: 6
    resources:
      requests:
        cpu: 500m
        memory: 256Mi
      limits:
        cpu: "1"
        memory: 1Gi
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
      - name: tmp
        mountPath: /tmp

- op: add
  path: /spec/template/spec/volumes/-
  value:
    name: tls
    secret:
      secretName: spac-tls
      defaultMode: 0440
- op: add
  path: /spec/template/spec/containers/0/volumeMounts/-
  value:
    name: tls
    mountPath: /var/run/spac/tls
    readOnly: true

# Servers (league, learner) speak TLS on their main port.
- op: add
  path: /spec/template/spec/containers/0/args/-
  value: --tls-cert=/var/run/spac/tls/tls.crt
- op: add
  path: /spec/template/spec/containers/0/args/-
  value: --tls-key=/var/run/spac/tls/tls.key

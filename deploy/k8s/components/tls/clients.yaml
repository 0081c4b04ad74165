# Clients (the learner towards the league, workers) verify servers against the CA.
- op: add
  path: /spec/template/spec/containers/0/args/-
  value: --tls-ca=/var/run/spac/tls/ca.crt

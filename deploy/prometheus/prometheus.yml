# Prometheus for deploy/compose.yaml (`--profile monitoring`): static targets on the compose
# service names, every spac process on its metrics port 9090 (GET /metrics). Add a job target
# per worker service you add. On Kubernetes, scrape by the pods' prometheus.io/* annotations
# instead (deploy/README.md).
global:
  scrape_interval: 15s
  evaluation_interval: 15s

scrape_configs:
  - job_name: spac-league
    static_configs:
      - targets: ["league:9090"]
  - job_name: spac-learner
    static_configs:
      - targets: ["learner:9090"]
  - job_name: spac-worker
    static_configs:
      - targets: ["worker-1:9090", "worker-2:9090"]
  - job_name: prometheus
    static_configs:
      - targets: ["localhost:9090"]

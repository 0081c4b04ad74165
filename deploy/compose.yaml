# One host, one process per container: league, learner and two workers on a private network.
#
#   export SPAC_WORKER_TOKEN=$(openssl rand -hex 32) SPAC_ADMIN_TOKEN=$(openssl rand -hex 32)
#   docker compose -f deploy/compose.yaml up -d --build
#   spac league standings --addr 127.0.0.1:50050 --run push-compose    # tokens from the env
#   docker compose -f deploy/compose.yaml down                          # volumes are kept
#
# Every process serves Prometheus metrics on :9090 (GET /metrics) inside the network; the league's
# is published on 127.0.0.1:9091 and the learner's on 127.0.0.1:9092. The optional `monitoring`
# profile adds Prometheus (127.0.0.1:9090, scraping all four, deploy/prometheus/prometheus.yml) and
# Grafana (127.0.0.1:3000, anonymous read-only, the spac dashboard from deploy/grafana/spac.json):
#
#   docker compose -f deploy/compose.yaml --profile monitoring up -d --build
#   docker compose -f deploy/compose.yaml --profile monitoring down
#
# The run resumes from the learner's newest checkpoint on the next `up` (--resume). Tokens come
# from the environment (a one-host setup; on Kubernetes they are files from a Secret); workers
# get only the worker token. Without a shell in the image, the league's health check is a league
# query (`spac league runs`); the learner has no client-side check, so workers only wait for it
# to start and retry until it serves (give_up_ms).
name: spac

x-spac: &spac
  image: ${SPAC_IMAGE:-spac:dev}
  user: "65532:65532"
  read_only: true
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]
  tmpfs: [/tmp]
  restart: unless-stopped
  networks: [spac]

x-worker: &worker
  <<: *spac
  depends_on:
    league: {condition: service_healthy}
    learner: {condition: service_started}
  environment:
    SPAC_LOG: ${SPAC_LOG:-info}
    SPAC_WORKER_TOKEN: ${SPAC_WORKER_TOKEN:?set SPAC_WORKER_TOKEN}
  deploy:
    resources:
      limits: {cpus: "1", memory: 512M}

services:
  league:
    <<: *spac
    build:
      context: ..
      dockerfile: deploy/docker/Dockerfile
    command:
      - league
      - --addr=0.0.0.0:50050
      - --health-addr=0.0.0.0:8081
      - --metrics-addr=0.0.0.0:9090
      - --db=/data/league.db
    environment:
      SPAC_LOG: ${SPAC_LOG:-info}
      SPAC_WORKER_TOKEN: ${SPAC_WORKER_TOKEN:?set SPAC_WORKER_TOKEN}
      SPAC_ADMIN_TOKEN: ${SPAC_ADMIN_TOKEN:?set SPAC_ADMIN_TOKEN}
    volumes:
      - league-data:/data
    ports:
      - "127.0.0.1:50050:50050"   # host-only: `spac league standings|watch --addr 127.0.0.1:50050`
      - "127.0.0.1:9091:9090"     # metrics: curl http://127.0.0.1:9091/metrics
    healthcheck:
      test: ["CMD", "spac", "league", "runs", "--addr", "127.0.0.1:50050"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 10s
    deploy:
      resources:
        limits: {cpus: "1", memory: 512M}

  learner:
    <<: *spac
    depends_on:
      league: {condition: service_healthy}
    command:
      - learner
      - --addr=0.0.0.0:50051
      - --health-addr=0.0.0.0:8081
      - --metrics-addr=0.0.0.0:9090
      - --league=league:50050
      - --run-id=push-compose
      - --game=push
      - --algo=spac-ddpg
      - --checkpoint-dir=/data/checkpoints
      - --resume
    environment:
      SPAC_LOG: ${SPAC_LOG:-info}
      SPAC_WORKER_TOKEN: ${SPAC_WORKER_TOKEN:?set SPAC_WORKER_TOKEN}
      SPAC_ADMIN_TOKEN: ${SPAC_ADMIN_TOKEN:?set SPAC_ADMIN_TOKEN}
    volumes:
      - learner-data:/data
    ports:
      - "127.0.0.1:9092:9090"     # metrics: curl http://127.0.0.1:9092/metrics
    # SIGTERM: the learner drains and writes its final checkpoint before exiting.
    stop_grace_period: 120s
    deploy:
      resources:
        limits: {cpus: "2", memory: 4G}

  # Two workers with distinct seeds (equal seeds would play identical episodes). Health (8081) and
  # metrics (9090) stay inside the network; Prometheus scrapes worker-1:9090 and worker-2:9090.
  worker-1:
    <<: *worker
    command: [worker, --learner=learner:50051, --league=league:50050, --run-id=push-compose,
              --game=push, --seed=1, --worker-id=worker-1, --health-addr=0.0.0.0:8081,
              --metrics-addr=0.0.0.0:9090]

  worker-2:
    <<: *worker
    command: [worker, --learner=learner:50051, --league=league:50050, --run-id=push-compose,
              --game=push, --seed=2, --worker-id=worker-2, --health-addr=0.0.0.0:8081,
              --metrics-addr=0.0.0.0:9090]

  # --- optional: `--profile monitoring` -------------------------------------------------------
  prometheus:
    image: prom/prometheus:v3.1.0
    profiles: [monitoring]
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=15d
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:9090:9090"
    read_only: true
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
    restart: unless-stopped
    networks: [spac]

  grafana:
    image: grafana/grafana:11.4.0
    profiles: [monitoring]
    depends_on: [prometheus]
    environment:
      # Host-only and read-only for anonymous visitors; sign in as admin to edit (Grafana asks
      # to change the default password admin/admin on the first login).
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_ANALYTICS_REPORTING_ENABLED: "false"
      GF_ANALYTICS_CHECK_FOR_UPDATES: "false"
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /etc/grafana/dashboards/spac.json
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/spac.json:/etc/grafana/dashboards/spac.json:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "127.0.0.1:3000:3000"
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
    restart: unless-stopped
    networks: [spac]

volumes:
  league-data:
  learner-data:
  prometheus-data:
  grafana-data:

networks:
  spac:

# Grafana data source for deploy/compose.yaml's `monitoring` profile: the compose Prometheus.
# The spac dashboard picks it through its ${datasource} variable.
apiVersion: 1
datasources:
  - name: Prometheus
    type: prometheus
    uid: prometheus
    access: proxy
    url: http://prometheus:9090
    isDefault: true
    editable: false

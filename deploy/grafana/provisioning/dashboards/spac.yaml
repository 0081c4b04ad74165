# Loads deploy/grafana/spac.json, which compose.yaml mounts at /etc/grafana/dashboards/spac.json.
apiVersion: 1
providers:
  - name: spac
    folder: spac
    type: file
    disableDeletion: true
    allowUiUpdates: false
    updateIntervalSeconds: 30
    options:
      path: /etc/grafana/dashboards
      foldersFromFilesStructure: false

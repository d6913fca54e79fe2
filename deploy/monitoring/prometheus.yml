# Prometheus for a Ray cluster started with deploy/ray/cluster.yaml: run it on the head
# (deploy/README.md, step 6):
#   prometheus --config.file=deploy/monitoring/prometheus.yml \
#     --web.listen-address=127.0.0.1:9090 --storage.tsdb.path=/tmp/prometheus
# It is Ray's own config (Ray writes it as session_latest/metrics/prometheus/prometheus.yml
# under its temp dir) plus the token: Ray 2.61 protects every node's metrics endpoint
# with the cluster's token. The head's Ray keeps the targets file up to date as nodes
# come and go (every node's --metrics-export-port, 8080 in cluster.yaml). Start it
# after `ray start` (step 6 of the README).
#
# Ports: Prometheus listens on 127.0.0.1:9090 (the dashboard asks it there:
# RAY_PROMETHEUS_HOST); it opens nothing else, and reaches the nodes on 8080 over the
# cluster's private network. KubeRay clusters use kube-prometheus-stack and
# deploy/kuberay/podmonitor.yaml instead.
global:
  scrape_interval: 10s
  evaluation_interval: 10s

scrape_configs:
  - job_name: ray
    # The file itself, not /tmp/ray's link to it: Prometheus watches the directory of the
    # file it names, and Ray rewrites the file in the session's directory (a link's
    # directory sees nothing). session_latest moves to a new session when Ray restarts:
    # the refresh picks that up.
    file_sd_configs:
      - files:
          - /tmp/ray/session_latest/prom_metrics_service_discovery.json
        refresh_interval: 30s
    authorization:
      type: Bearer
      credentials_file: /home/ray/.ray/auth_token

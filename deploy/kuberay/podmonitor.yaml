# Prometheus (kube-prometheus-stack, installed in namespace prometheus-system as
# "prometheus", deploy/README.md step 6) scrapes the metrics port (8080) of every
# pod of the RayCluster `legbots`: Ray's metrics and legbots' (README.md, Ray).
# Opens no port. With Ray's token auth the metrics endpoint asks for the token too:
# the Secret legbots-ray-token must exist in Prometheus' namespace as well.
apiVersion: monitoring.coreos.com/v1
kind: PodMonitor
metadata:
  name: legbots-ray
  namespace: prometheus-system
  labels:
    release: prometheus          # kube-prometheus-stack selects monitors by this label
spec:
  namespaceSelector:
    any: true
  selector:
    matchLabels:
      ray.io/cluster: legbots
  podMetricsEndpoints:
    - port: metrics
      interval: 15s
      authorization:
        type: Bearer
        credentials: {name: legbots-ray-token, key: token}
      relabelings:
        - sourceLabels: [__meta_kubernetes_pod_label_ray_io_cluster]
          targetLabel: ray_io_cluster

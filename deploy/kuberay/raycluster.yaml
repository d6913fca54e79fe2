# KubeRay RayCluster for legbots: `kubectl apply -f deploy/kuberay/raycluster.yaml`
# (deploy/README.md, step 4). Needs the KubeRay operator (1.3 or later) and the
# Secrets and ConfigMap of step 4: legbots-ray-token, legbots-store, legbots-zenoh-tls,
# legbots-zenoh-router.
#
# Ports, and why (pod network only: the head Service is ClusterIP; nothing is exposed
# outside the Kubernetes cluster; reach the dashboard and the viewers' router with
# `kubectl port-forward`):
#   6379  GCS (head): worker pods register with it
#   8265  dashboard and Ray Jobs API (head): the RayJob submitter posts the job there
#   8080  metrics (every pod): Prometheus scrapes it (deploy/kuberay/podmonitor.yaml)
#   7447  zenoh hub (head, LEGBOTS_ZENOH_OPEN=1): evaluators publish live states to it
#   7448  zenoh router for viewers (head, sidecar): deploy/zenoh/router.json5
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: legbots
  labels:
    app.kubernetes.io/name: legbots
spec:
  rayVersion: "2.61.0"
  enableInTreeAutoscaling: true
  headGroupSpec:
    rayStartParams:
      num-cpus: "0"                 # the head runs drivers and Ray's services only
      dashboard-host: "0.0.0.0"     # the pod's address: the submitter reaches it in-cluster
      metrics-export-port: "8080"
    template:
      spec:
        containers:
          - name: ray-head
            image: REGISTRY/legbots:0.1.0   # built from deploy/Dockerfile
            ports:
              - {containerPort: 6379, name: gcs-server}
              - {containerPort: 8265, name: dashboard}
              - {containerPort: 8080, name: metrics}
              - {containerPort: 7447, name: zenoh-hub}
            env:
            - name: POD_IP
              valueFrom: {fieldRef: {fieldPath: status.podIP}}
            # legbots processes advertise the pod's address, not loopback (README.md, Ray)
            - name: LEGBOTS_RAY_NODE_IP
              value: "$(POD_IP)"
            - name: LEGBOTS_STORE          # one store for every node
              value: "s3://REPLACE-ME-bucket/legbots"
            - name: LEGBOTS_STORE_OPTIONS  # fsspec options as JSON; "{}" with IAM roles
              valueFrom: {secretKeyRef: {name: legbots-store, key: options}}
            - name: RAY_AUTH_TOKEN         # the cluster's token: every node and client
              valueFrom: {secretKeyRef: {name: legbots-ray-token, key: token}}
            - name: OPENBLAS_NUM_THREADS
              value: "1"
            # a run that streams listens for its evaluators on the pod's address (only
            # the head's drivers listen)
            - name: LEGBOTS_ZENOH_OPEN
              value: "1"
            - name: LEGBOTS_ZENOH
              value: "tcp/$(POD_IP):7447"
            # the dashboard's Metrics tab asks kube-prometheus-stack (step 6); the
            # browser reaches Grafana through kubectl port-forward on 127.0.0.1:3000
            - name: RAY_PROMETHEUS_HOST
              value: "http://prometheus-kube-prometheus-prometheus.prometheus-system.svc:9090"
            - name: RAY_GRAFANA_HOST
              value: "http://prometheus-grafana.prometheus-system.svc:80"
            - name: RAY_GRAFANA_IFRAME_HOST
              value: "http://127.0.0.1:3000"
            resources:
              requests: {cpu: "2", memory: 8Gi}
              limits: {cpu: "2", memory: 8Gi}
          - name: zenoh-router
            image: eclipse/zenoh:1.10.2
            # connects to the hub of the driver in this pod; listens for viewers on 7448
            args: ["-c", "/etc/zenoh/config/router.json5", "-e", "tcp/$(POD_IP):7447",
                   "--rest-http-port", "none"]
            env:
              - name: POD_IP
                valueFrom: {fieldRef: {fieldPath: status.podIP}}
            ports:
              - {containerPort: 7448, name: zenoh-viewers}
            volumeMounts:
              - {name: zenoh-router, mountPath: /etc/zenoh/config, readOnly: true}
              - {name: zenoh-tls, mountPath: /etc/zenoh/tls, readOnly: true}
            resources:
              requests: {cpu: 250m, memory: 256Mi}
              limits: {cpu: "1", memory: 512Mi}
        volumes:
          - name: zenoh-router
            configMap: {name: legbots-zenoh-router}
          - name: zenoh-tls
            secret: {secretName: legbots-zenoh-tls}
  workerGroupSpecs:
    - groupName: evaluators
      replicas: 4
      minReplicas: 0
      maxReplicas: 16
      rayStartParams:
        metrics-export-port: "8080"
      template:
        spec:
          containers:
            - name: ray-worker
              image: REGISTRY/legbots:0.1.0
              ports:
                - {containerPort: 8080, name: metrics}
              env:
              - name: POD_IP
                valueFrom: {fieldRef: {fieldPath: status.podIP}}
              # legbots processes advertise the pod's address, not loopback (README.md, Ray)
              - name: LEGBOTS_RAY_NODE_IP
                value: "$(POD_IP)"
              - name: LEGBOTS_STORE          # one store for every node
                value: "s3://REPLACE-ME-bucket/legbots"
              - name: LEGBOTS_STORE_OPTIONS  # fsspec options as JSON; "{}" with IAM roles
                valueFrom: {secretKeyRef: {name: legbots-store, key: options}}
              - name: RAY_AUTH_TOKEN         # the cluster's token: every node and client
                valueFrom: {secretKeyRef: {name: legbots-ray-token, key: token}}
              - name: OPENBLAS_NUM_THREADS
                value: "1"
              resources:                 # 8 CPUs: 8 evaluators per pod
                requests: {cpu: "8", memory: 16Gi}
                limits: {cpu: "8", memory: 16Gi}

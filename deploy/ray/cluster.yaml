# Ray cluster launcher config: `ray up deploy/ray/cluster.yaml` (deploy/README.md, step 3).
#
# Cloud-neutral except for two places, marked PROVIDER: `provider` and each node type's
# `node_config`. This example is AWS (EC2); for GCP or Azure replace those two with
# the provider's own keys (Ray's docs: "Cluster launcher configurations").
#
# Ports, and why they are open (nothing else listens beyond loopback):
#   6379  GCS, on the head: worker nodes register with it (private network only)
#   8080  each node's metrics endpoint (--metrics-export-port): Prometheus on the
#         head scrapes it (private network only)
#   7447  the zenoh hub of the running campaign, on the head (LEGBOTS_ZENOH_OPEN=1):
#         the evaluators on the worker nodes publish their live states to it
#   Ray's node-to-node ports (raylet, object manager, workers), private network only.
# The security group Ray creates opens these between the cluster's own nodes and
# SSH (22) to the machine that runs `ray up`. The dashboard (8265), Prometheus
# (9090) and Grafana (3000) listen on the head's loopback only; the zenoh router for
# outside viewers (7448, TLS with client certificates, deploy/zenoh/router.json5) on
# the head's addresses, which the security group keeps closed from outside. Reach
# them through SSH (`ray dashboard`, or ssh -L).
cluster_name: legbots

max_workers: 8              # worker nodes at most
upscaling_speed: 1.0
idle_timeout_minutes: 10

docker:
  image: REGISTRY/legbots:0.1.0   # built from deploy/Dockerfile (step 1)
  container_name: legbots
  pull_before_run: true
  # host networking (Ray's default with docker): the node's private IP is the container's
  run_options:
    - --ulimit nofile=65536:65536
    # Ray's temp dir on the host too: Grafana (a container of its own on the head)
    # reads Ray's provisioning and dashboards there (deploy/README.md, step 6)
    - -v /tmp/ray:/tmp/ray

provider:                   # PROVIDER
  type: aws
  region: eu-west-3
  availability_zone: eu-west-3a,eu-west-3b
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu

available_node_types:
  head:
    # The head runs the drivers (one per campaign: coordinators, the zenoh hub) and
    # Ray's services; no evaluator is placed there.
    resources: {"CPU": 0}
    node_config:            # PROVIDER
      InstanceType: m7i.xlarge
      ImageId: ami-REPLACE-ME    # an Ubuntu 22.04 image with docker (Ray's docs list some)
      IamInstanceProfile:
        Name: legbots-node       # reads and writes the store bucket (step 2)
  evaluator:
    min_workers: 0
    max_workers: 8
    resources: {}           # the instance's CPUs: one evaluator each
    node_config:            # PROVIDER
      InstanceType: c7i.4xlarge
      ImageId: ami-REPLACE-ME
      IamInstanceProfile:
        Name: legbots-node

head_node_type: head

# The cluster's Ray token (Ray 2.61 authenticates every client and node with it):
# the one made on your machine in step 3, copied to every node.
file_mounts:
  /home/ray/.ray/auth_token: ~/.ray/auth_token

initialization_commands: []
setup_commands: []

# LEGBOTS_RAY_NODE_IP: legbots processes (drivers) advertise the node's private
# address instead of loopback (README.md, Ray). LEGBOTS_STORE: one store for every
# node. On the head only, LEGBOTS_ZENOH_OPEN=1 and LEGBOTS_ZENOH: a run that streams
# listens for its evaluators on the head's private address. Ray Jobs' drivers run on
# the head and inherit these.
head_start_ray_commands:
  - ray stop
  - >-
    export LEGBOTS_RAY_NODE_IP=$(hostname -I | awk '{print $1}') LEGBOTS_ZENOH_OPEN=1
    LEGBOTS_STORE=s3://REPLACE-ME-bucket/legbots;
    export LEGBOTS_ZENOH=tcp/$LEGBOTS_RAY_NODE_IP:7447
    RAY_PROMETHEUS_HOST=http://127.0.0.1:9090 RAY_GRAFANA_HOST=http://127.0.0.1:3000
    RAY_GRAFANA_IFRAME_HOST=http://127.0.0.1:3000;
    ulimit -n 65536;
    ray start --head --port=6379 --num-cpus=0 --dashboard-host=127.0.0.1
    --metrics-export-port=8080 --autoscaling-config=~/ray_bootstrap_config.yaml
    --disable-usage-stats

worker_start_ray_commands:
  - ray stop
  - >-
    export LEGBOTS_RAY_NODE_IP=$(hostname -I | awk '{print $1}')
    LEGBOTS_STORE=s3://REPLACE-ME-bucket/legbots;
    ulimit -n 65536;
    ray start --address=$RAY_HEAD_IP:6379 --metrics-export-port=8080 --disable-usage-stats

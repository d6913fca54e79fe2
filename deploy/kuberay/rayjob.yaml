# KubeRay RayJob: the corpus campaign as a Ray Job on the RayCluster `legbots`
# (deploy/kuberay/raycluster.yaml): `kubectl apply -f deploy/kuberay/rayjob.yaml`
# (deploy/README.md, step 5). The job's driver runs on the head pod and survives the
# submitter and your kubectl; submitting the same campaign again resumes its runs
# from the store's ledgers.
#
# The entrypoint is a plain `legbots submit` (README.md, Command line), run by Ray's
# job supervisor through a shell on the head, where $LEGBOTS_RAY_NODE_IP is the head
# pod's address: the campaign's zenoh hub listens there for the evaluators
# (LEGBOTS_ZENOH_OPEN=1 on the head) and the router sidecar relays to viewers.
# --workers: the cluster's evaluator CPUs (4 pods of 8 CPUs in raycluster.yaml).
# tests/deploy/test_deploy.py parses this command with the CLI, and
# tests/services/test_multinode.py runs it on a three-node local cluster.
# Opens no port: it talks to the head's dashboard (8265) inside the cluster.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: legbots-corpus
spec:
  clusterSelector:
    ray.io/cluster: legbots
  entrypoint: legbots submit /opt/legbots/experiments/corpus_campaign.toml --workers 32 --stream tcp/$LEGBOTS_RAY_NODE_IP:7447 --quiet
  submissionMode: K8sJobMode
  submitterPodTemplate:
    spec:
      restartPolicy: Never
      containers:
        - name: ray-job-submitter
          image: REGISTRY/legbots:0.1.0
          env:
            - name: RAY_AUTH_TOKEN       # the Jobs API asks for the cluster's token
              valueFrom: {secretKeyRef: {name: legbots-ray-token, key: token}}
          resources:
            requests: {cpu: 200m, memory: 512Mi}
            limits: {cpu: "1", memory: 1Gi}

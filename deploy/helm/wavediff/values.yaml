# wavediff's Helm chart: docs/kubernetes.md explains every knob, the topology and the measured limits.
# Render offline:  helm template wavediff deploy/helm/wavediff -f my-values.yaml

# The image of the API and the workers (docker/Dockerfile; docker/Dockerfile.cuda for GPU workers, see
# worker.gpuImage). Both run as UID 10001 with a read-only root filesystem (/tmp is an emptyDir).
image:
  repository: wavediff
  tag: cpu
  pullPolicy: IfNotPresent
imagePullSecrets: []

# Redis key prefix (WAVEDIFF_NAMESPACE) shared by the API and the workers; several deployments may share one
# Redis under different prefixes. A model's jobs are on the stream "<queueNamespace>:jobs:<model>".
queueNamespace: wavediff

# One worker Deployment (and autoscaler, and PodDisruptionBudget) per entry. `name` is the model's name: its
# stream, its /readyz entry and the `model` of its jobs. `model` is the worker's --model: a bundled model's
# name or a folder inside the image or a mounted volume (its folder name must equal `name`); default `name`.
# Any key of `worker` below may be set per model and replaces the default for that model only, e.g.:
#   - name: table
#     gpu: 1                # a GPU worker: nvidia.com/gpu, node selector, tolerations, --device cuda
#     maxReplicas: 8
models:
  - name: chair

# Defaults for every model's workers.
worker:
  threads: 2               # torch CPU threads (--threads)
  maxBatch: 8              # shapes sampled together (--max-batch)
  # After SIGTERM a worker stops taking jobs and lets its running batch finish for this long, then hands the
  # batch back to the queue (another worker re-runs it). terminationGracePeriodSeconds is this plus
  # drainMarginSeconds, so Kubernetes never SIGKILLs a worker that is still draining.
  drainTimeoutSeconds: 60
  drainMarginSeconds: 30
  extraArgs: []            # more `wavediff worker` flags, e.g. ["--formats", "glb,ply"]
  extraEnv: []
  replicas: 1              # with autoscaling.mode none
  minReplicas: 0           # KEDA: 0 scales an idle model to zero pods (the HPA alternative keeps at least 1)
  maxReplicas: 4
  # Autoscaling targets (both KEDA and the HPA): one more worker per this many queued jobs, and at least one
  # worker per this many jobs held (running or batched) by workers.
  queuedPerWorker: 4
  heldPerWorker: 8         # = maxBatch: a worker holds up to maxBatch jobs at once
  resources:
    requests: {cpu: "2", memory: 3Gi}
    limits: {memory: 6Gi}
  gpu: 0                   # GPUs per worker; > 0 makes a GPU worker
  gpuResourceName: nvidia.com/gpu
  image: {}                # overrides of the top-level image for this model's workers
  gpuImage: {tag: cuda}    # image overrides for GPU workers (docker/Dockerfile.cuda)
  gpuNodeSelector: {nvidia.com/gpu.present: "true"}   # the label NVIDIA's GPU feature discovery sets
  gpuTolerations:
    - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
  nodeSelector: {}
  tolerations: []
  affinity: {}
  podDisruptionBudget:
    maxUnavailable: 1      # voluntary evictions (node drains) take one worker of a model at a time
  podAnnotations: {}

api:
  replicas: 2              # stateless: every replica talks to the same Redis
  port: 8000
  service:
    type: ClusterIP        # LoadBalancer, or an Ingress in front, for N replicas behind a load balancer
    port: 80
    annotations: {}
  apiKeySecret: {name: "", key: api-key}   # a Secret with the API key: /v1 then needs "Bearer <key>"
  maxQueue: 256
  extraArgs: []
  extraEnv: []
  resources:
    requests: {cpu: 500m, memory: 256Mi}
    limits: {memory: 1Gi}
  podDisruptionBudget:
    minAvailable: 1
  # Prometheus scrape annotations on the API pods: /metrics is the whole fleet's (every replica renders the
  # same counters from Redis), what the HPA alternative reads through prometheus-adapter.
  prometheusScrape: true
  nodeSelector: {}
  tolerations: []
  affinity: {}
  podAnnotations: {}

# keda: a ScaledObject per model (redis-streams triggers on its stream and consumer group; scale to zero).
# hpa: a HorizontalPodAutoscaler per model on the Prometheus metrics wavediff_queue_depth and
#      wavediff_jobs_in_flight, through prometheus-adapter's external metrics API (no scale to zero).
# none: fixed worker.replicas.
autoscaling:
  mode: keda
  pollingIntervalSeconds: 15
  cooldownSeconds: 300          # KEDA: idle this long before scaling to zero
  scaleDownStabilizationSeconds: 300
  hpa:
    queueDepthMetric: wavediff_queue_depth
    inFlightMetric: wavediff_jobs_in_flight

redis:
  # internal: a one-pod StatefulSet with a PersistentVolumeClaim and the append-only file (fsync always).
  # external: a Redis (>= 7 for KEDA's lag trigger) you run or rent, at `url`, e.g. rediss://HOST:6380/0.
  mode: internal
  url: ""                  # external only; keep the password out of it (auth below)
  username: ""             # an ACL user (WAVEDIFF_REDIS_USERNAME); empty: the default user
  auth:
    existingSecret: ""     # a Secret with the password under passwordKey (both modes)
    passwordKey: password
    password: ""           # or the chart makes that Secret from this value (for trying it out)
  tls:
    caSecret: ""           # a Secret with the CA that signed an external rediss:// server's certificate
    caKey: ca.crt
  internal:
    image: {repository: redis, tag: 7.2-alpine, pullPolicy: IfNotPresent}
    appendfsync: always    # every accepted job is on disk before Redis answers (docs/reliability.md)
    maxmemory: 2gb         # noeviction: past it, submissions fail (503) instead of jobs vanishing
    storage:
      size: 8Gi
      storageClassName: ""
    resources:
      requests: {cpu: 250m, memory: 2560Mi}
      limits: {memory: 3Gi}
    nodeSelector: {}
    tolerations: []

# Default values for the rayfarm chart. values.schema.json beside this file checks every
# key: a misspelt key fails `helm install` instead of being silently ignored.

# -- Override the chart name used in resource names and the app.kubernetes.io/name label.
nameOverride: ""
# -- Override the full resource name prefix (default: "<release>-<chart>", or the release
# name alone when it already contains the chart name).
fullnameOverride: ""

# Container images. An empty tag means the chart's appVersion.
image:
  # The operator: the RenderJob controller and the orchestrator (gRPC) of every job.
  operator:
    # -- Operator image repository.
    repository: rayfarm/operator
    # -- Operator image tag (default: the chart's appVersion).
    tag: ""
    # -- Pull policy of the operator's container.
    pullPolicy: IfNotPresent
  # The worker pods the operator starts for each RenderJob (passed to the operator as
  # RAYFARM_WORKER_IMAGE; a RenderJob's spec.images.worker overrides it).
  worker:
    # -- Worker image repository.
    repository: rayfarm/worker
    # -- Worker image tag (default: the chart's appVersion).
    tag: ""
    # -- Pull policy of the worker containers (passed as RAYFARM_WORKER_IMAGE_PULL_POLICY).
    pullPolicy: IfNotPresent
  # The Redis ray-queue shards of each RenderJob (passed as RAYFARM_REDIS_IMAGE; a
  # RenderJob's spec.images.redis overrides it).
  redis:
    # -- Redis image repository.
    repository: redis
    # -- Redis image tag.
    tag: 7-alpine
    # -- Pull policy of the Redis containers (passed as RAYFARM_REDIS_IMAGE_PULL_POLICY).
    pullPolicy: IfNotPresent
  # The `rayfarm` command-line tool (prepare, render, inspect). The chart starts no pod
  # from it; NOTES.txt uses it to show how to prepare a scene inside the cluster.
  cli:
    # -- CLI image repository.
    repository: rayfarm/cli
    # -- CLI image tag (default: the chart's appVersion).
    tag: ""
    # -- Pull policy for pods run from the CLI image.
    pullPolicy: IfNotPresent

# -- Secrets for pulling the operator image from a private registry
# (a list of {name: SECRET}).
imagePullSecrets: []

# -- Log filter of the operator (RUST_LOG syntax: error, warn, info, debug, trace, or
# per-module directives such as "info,rayfarm_operator=debug").
logLevel: info

# -- Log format of the operator: "text" (human-readable lines) or "json" (one object per
# line, for log collectors).
logFormat: text

# -- Resources of the operator container. The operator only holds bag metadata; the
# rendering happens in the worker pods, sized by each RenderJob's workerResources.
resources:
  requests:
    cpu: 100m
    memory: 128Mi
  limits:
    memory: 1Gi

# The operator's ServiceAccount.
serviceAccount:
  # -- Create a ServiceAccount for the operator.
  create: true
  # -- Name of the ServiceAccount (default: the full name when create is true,
  # "default" otherwise).
  name: ""
  # -- Annotations of the ServiceAccount (for example an IAM role for S3 access).
  annotations: {}

# RBAC of the operator (templates/clusterrole.yaml lists the rules).
rbac:
  # -- Create the ClusterRole and ClusterRoleBinding the operator needs (it watches
  # RenderJobs in every namespace).
  create: true

# The operator's metrics endpoint.
metrics:
  # -- Port of the operator's Prometheus /metrics endpoint (also its liveness and
  # readiness probe). The orchestrator's metrics (rayfarm_queue_bags, rayfarm_workers,
  # rayfarm_paths) are served here too.
  port: 9090

# -- First port of the orchestrators' gRPC servers: the operator serves each running
# RenderJob's orchestrator on a port from this base upwards. The Service exposes the
# base port as the named port "grpc".
grpcPortBase: 50051

# Prometheus Operator integration (needs the monitoring.coreos.com/v1 CRDs, for example
# from kube-prometheus-stack).
serviceMonitor:
  # -- Create a ServiceMonitor for the operator's Service and a PodMonitor for the
  # worker pods of every RenderJob.
  enabled: false
  # -- Scrape interval of both monitors.
  interval: 15s
  # -- Extra labels on both monitors, to match the Prometheus' monitor selectors
  # (kube-prometheus-stack selects `release: <its release name>` by default).
  labels: {}

# Grafana dashboards, shipped as ConfigMaps for Grafana's dashboard sidecar.
dashboards:
  # -- Create one ConfigMap per file in the chart's dashboards/ folder.
  enabled: true
  # -- Labels of the dashboard ConfigMaps; the sidecar loads ConfigMaps carrying them.
  labels:
    grafana_dashboard: "1"
  # -- Namespace of the dashboard ConfigMaps (default: the release namespace). Set it to
  # Grafana's namespace when its sidecar watches only that one.
  namespace: ""

# -- Annotations added to the operator pod.
podAnnotations: {}

# -- Pod-level security context of the operator (the images run as distroless "nonroot",
# uid and gid 65532).
podSecurityContext:
  runAsNonRoot: true
  runAsUser: 65532
  runAsGroup: 65532
  fsGroup: 65532
  seccompProfile:
    type: RuntimeDefault

# -- Container-level security context of the operator. The root filesystem is read-only;
# the chart mounts an emptyDir at /tmp.
securityContext:
  runAsNonRoot: true
  runAsUser: 65532
  runAsGroup: 65532
  readOnlyRootFilesystem: true
  allowPrivilegeEscalation: false
  capabilities:
    drop:
      - ALL
  seccompProfile:
    type: RuntimeDefault

# -- Node selector of the operator pod.
nodeSelector: {}

# -- Tolerations of the operator pod.
tolerations: []

# -- Affinity of the operator pod.
affinity: {}

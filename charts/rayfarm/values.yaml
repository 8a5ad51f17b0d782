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
    # -- Pull policy of the worker containers (passed as RAYFARM_WORKER_IMAGE_PULL_POLICY;
    # the operator sets it on every worker Deployment).
    pullPolicy: IfNotPresent
  # The Redis ray-queue shards of each RenderJob (passed as RAYFARM_REDIS_IMAGE; a
  # RenderJob's spec.images.redis overrides it).
  redis:
    # -- Redis image repository.
    repository: redis
    # -- Redis image tag.
    tag: 7-alpine
    # -- Pull policy of the Redis containers (passed as RAYFARM_REDIS_IMAGE_PULL_POLICY;
    # the operator sets it on every shard StatefulSet).
    pullPolicy: IfNotPresent
  # The `rayfarm` command-line tool (prepare, render, inspect): the operator runs it as
  # the Job that prepares a RenderJob's .pbrt scene (passed as RAYFARM_CLI_IMAGE; a
  # RenderJob's spec.images.cli overrides it); NOTES.txt shows it too.
  cli:
    # -- CLI image repository.
    repository: rayfarm/cli
    # -- CLI image tag (default: the chart's appVersion).
    tag: ""
    # -- Pull policy for pods run from the CLI image.
    pullPolicy: IfNotPresent

# -- Secrets for pulling images from a private registry (a list of {name: SECRET}): the
# operator's pod uses them, and the operator puts the same names on every worker and
# Redis pod it creates, so a Secret of that name must exist in each RenderJob's namespace.
imagePullSecrets: []

# -- Namespaces whose RenderJobs this operator reconciles. Empty: every namespace, with a
# ClusterRole. Set (e.g. [renders, previz]): a Role and RoleBinding in each of them (and
# in the release namespace, for the orchestrator Services), so the operator can read
# Secrets only there.
watchNamespaces: []

# -- On `helm uninstall`, a pre-delete hook (a Job running `rayfarm-operator drain` from
# the operator image, as the operator's ServiceAccount) deletes every RenderJob the
# operator watches and waits until the running operator has cleaned each up. Without it,
# RenderJobs left behind keep their finalizer with no operator to remove it, and
# `kubectl delete rj` hangs. The CRD itself stays (Helm never deletes crds/).
cleanupOnUninstall: true

# NetworkPolicies (enforced only by network plugins that implement them).
networkPolicy:
  # -- Limit ingress of the operator pod to the orchestrators' gRPC ports from rayfarm
  # worker pods and to the metrics port. (Each job's Redis shards always get a
  # NetworkPolicy from the operator: only the job's pods and the operator reach them.)
  enabled: true

# -- Log filter of the operator (RUST_LOG syntax: error, warn, info, debug, trace, or
# per-module directives such as "info,rayfarm_operator=debug").
logLevel: info

# -- Log format of the operator: "text" (human-readable lines) or "json" (one object per
# line, for log collectors).
logFormat: text

# -- Resources of the operator container. The rendering happens in the worker pods
# (sized by each RenderJob's workerResources); the operator holds bag metadata and, when
# a job finishes, its image: the Accum workers' films are read from the Redis shards one
# row band (at most 64 MiB) at a time, so it holds the resolved image, each pixel's
# sample count and the encoded EXR and PNG, about 29 bytes per pixel on top of ~250 MB.
# Peak of one job through `rayfarm-operator local` (bench/film-memory.sh, 1 spp):
#   1920x1080 (2.1 Mpixel)    280 MiB
#   3840x2160 (8.3 Mpixel)    420 MiB
#   7680x4320 (33.2 Mpixel)   1.1 GiB
# The 3Gi limit holds an 8K job and two 4K jobs finishing at once; add 1 GiB per further
# 8K job (33 Mpixel) that may finish at the same time. The operator reads its limit
# (RAYFARM_MEMORY_LIMIT, from the container's) and refuses a RenderJob whose image could
# not be assembled within it (32 bytes per pixel and 256 MiB), naming the figures.
resources:
  requests:
    cpu: 100m
    memory: 256Mi
  limits:
    memory: 3Gi

# -- Operator replicas. They elect a leader over a Lease (one reconciles and serves the
# jobs' orchestrators); with 2, the other takes over within seconds of the leader's death
# and each running render continues from its journal on the job's shards.
replicas: 1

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

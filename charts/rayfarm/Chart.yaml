# Helm chart for the rayfarm operator: the RenderJob controller (which also serves the
# orchestrator's gRPC API to the workers it starts), its RBAC, metrics Service,
# optional Prometheus Operator monitors and Grafana dashboards.
#
# The RenderJob CRD lives in crds/renderjob.yaml. It is generated from the Rust types by
# `rayfarm-operator crdgen`: do not edit it by hand. Helm installs files in crds/ on the
# first install only; apply the CRD with kubectl to upgrade it.
apiVersion: v2
name: rayfarm
description: >-
  Distributed path tracer for scenes too big for one machine: a Kubernetes operator
  that renders RenderJob resources on a pool of workers sized per scene treelet.
type: application
version: 0.1.0
appVersion: "0.1.0"
kubeVersion: ">=1.29.0-0"
keywords:
  - rendering
  - path-tracing
  - operator

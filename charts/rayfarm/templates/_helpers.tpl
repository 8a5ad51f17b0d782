{{/*
Shared template helpers of the rayfarm chart.
*/}}

{{/*
The chart name, or nameOverride. Truncated to 63 characters: Kubernetes names and
label values are limited to that.
*/}}
{{- define "rayfarm.name" -}}
{{- default .Chart.Name .Values.nameOverride | trunc 63 | trimSuffix "-" }}
{{- end }}

{{/*
The fully qualified name used as the prefix of every object: fullnameOverride, else
"<release>-<name>", or the release name alone when it already contains the name.
*/}}
{{- define "rayfarm.fullname" -}}
{{- if .Values.fullnameOverride }}
{{- .Values.fullnameOverride | trunc 63 | trimSuffix "-" }}
{{- else }}
{{- $name := default .Chart.Name .Values.nameOverride }}
{{- if contains $name .Release.Name }}
{{- .Release.Name | trunc 63 | trimSuffix "-" }}
{{- else }}
{{- printf "%s-%s" .Release.Name $name | trunc 63 | trimSuffix "-" }}
{{- end }}
{{- end }}
{{- end }}

{{/*
"name-version" for the helm.sh/chart label.
*/}}
{{- define "rayfarm.chart" -}}
{{- printf "%s-%s" .Chart.Name .Chart.Version | replace "+" "_" | trunc 63 | trimSuffix "-" }}
{{- end }}

{{/*
Labels that select the operator's pods. Every workload of this chart is the operator,
so the component is part of the selector: worker pods (created by the operator, with
app.kubernetes.io/component=worker) never match it. Selectors are immutable: do not
change these on upgrade.
*/}}
{{- define "rayfarm.selectorLabels" -}}
app.kubernetes.io/name: {{ include "rayfarm.name" . }}
app.kubernetes.io/instance: {{ .Release.Name }}
app.kubernetes.io/component: operator
{{- end }}

{{/*
Common labels of every object of the chart.
*/}}
{{- define "rayfarm.labels" -}}
helm.sh/chart: {{ include "rayfarm.chart" . }}
{{ include "rayfarm.selectorLabels" . }}
app.kubernetes.io/part-of: rayfarm
{{- if .Chart.AppVersion }}
app.kubernetes.io/version: {{ .Chart.AppVersion | quote }}
{{- end }}
app.kubernetes.io/managed-by: {{ .Release.Service }}
{{- end }}

{{/*
The operator's ServiceAccount name.
*/}}
{{- define "rayfarm.serviceAccountName" -}}
{{- if .Values.serviceAccount.create }}
{{- default (include "rayfarm.fullname" .) .Values.serviceAccount.name }}
{{- else }}
{{- default "default" .Values.serviceAccount.name }}
{{- end }}
{{- end }}

{{/*
"repository:tag" of one of .Values.image's entries; an empty tag means the appVersion.
Usage: include "rayfarm.image" (list . .Values.image.worker)
*/}}
{{- define "rayfarm.image" -}}
{{- $root := index . 0 }}
{{- $image := index . 1 }}
{{- printf "%s:%s" $image.repository (default $root.Chart.AppVersion $image.tag) }}
{{- end }}

{{/*
The namespaces that get a Role when watchNamespaces is set: each watched one and the
release namespace (orchestrator Services of jobs elsewhere go there), as a JSON list.
*/}}
{{- define "rayfarm.roleNamespaces" -}}
{{- append .Values.watchNamespaces .Release.Namespace | uniq | toJson }}
{{- end }}

{{/*
The operator's RBAC rules, shared by the ClusterRole and the per-namespace Roles.
*/}}
{{- define "rayfarm.rules" -}}
# The custom resource it reconciles: watched, finalizer patches, `drain` deletes.
- apiGroups: ["rayfarm.dev"]
  resources: ["renderjobs"]
  verbs: ["list", "watch", "patch", "delete"]
# Phase, progress, allocation and conditions (server-side apply).
- apiGroups: ["rayfarm.dev"]
  resources: ["renderjobs/status"]
  verbs: ["patch"]
# Owned objects carry blockOwnerDeletion, which needs this where the
# OwnerReferencesPermissionEnforcement admission plugin runs (the e2e cluster enables it).
- apiGroups: ["rayfarm.dev"]
  resources: ["renderjobs/finalizers"]
  verbs: ["update"]
# Every object below is written with server-side apply: a patch, which the API server also
# authorizes as create when the object does not exist yet; and, where
# OwnerReferencesPermissionEnforcement runs, changing an existing object's ownerReferences
# (one left by an earlier RenderJob of the same name) needs delete ("cannot set an
# ownerRef on a resource you can't delete"), and blockOwnerDeletion needs the finalizers
# grant above ("cannot set blockOwnerDeletion if an ownerReference refers to a resource
# you can't set finalizers on") - both seen on the e2e cluster.
#
# One worker Deployment per service and the Redis shard StatefulSet: also watched (a
# change wakes the RenderJob) and deleted as collections (by the job's label) by cleanup;
# the StatefulSet is read back for its ready replicas.
- apiGroups: ["apps"]
  resources: ["deployments"]
  verbs: ["list", "watch", "create", "patch", "delete", "deletecollection"]
- apiGroups: ["apps"]
  resources: ["statefulsets"]
  verbs: ["get", "list", "watch", "create", "patch", "delete", "deletecollection"]
# The Job that prepares a RenderJob's .pbrt scene: watched (a finished one wakes its
# RenderJob), read back for its state, removed with the job's other objects.
- apiGroups: ["batch"]
  resources: ["jobs"]
  verbs: ["get", "list", "watch", "create", "patch", "delete", "deletecollection"]
# The shards' headless Service and the orchestrator Service.
- apiGroups: [""]
  resources: ["services"]
  verbs: ["create", "patch", "delete"]
# The per-job token Secret (applied), and the user's storage Secret (read).
- apiGroups: [""]
  resources: ["secrets"]
  verbs: ["get", "create", "patch", "delete"]
# Worker pods, watched to notice failures (crash loops, OOM kills, unschedulable pods);
# the leading operator replica labels its own pod (the orchestrator Services select it).
- apiGroups: [""]
  resources: ["pods"]
  verbs: ["list", "watch", "patch"]
# The Lease the operator's replicas elect their leader over.
- apiGroups: ["coordination.k8s.io"]
  resources: ["leases"]
  verbs: ["get", "create", "update"]
# The NetworkPolicy that limits each job's Redis shards to the job's pods.
- apiGroups: ["networking.k8s.io"]
  resources: ["networkpolicies"]
  verbs: ["create", "patch", "delete", "deletecollection"]
# Events on RenderJobs (a repeated event is patched).
- apiGroups: ["events.k8s.io"]
  resources: ["events"]
  verbs: ["create", "patch"]
{{- end }}

{{/*
The names of .Values.imagePullSecrets, comma-separated.
*/}}
{{- define "rayfarm.pullSecretNames" -}}
{{- $names := list }}
{{- range .Values.imagePullSecrets }}{{- $names = append $names .name }}{{- end }}
{{- join "," $names }}
{{- end }}

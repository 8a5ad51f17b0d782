{{- if .Values.rbac.create }}
# Least privilege: exactly the verbs the operator uses, in every namespace that holds
# RenderJobs. Everything it creates is owned by (and deleted with) a RenderJob.
apiVersion: rbac.authorization.k8s.io/v1
kind: ClusterRole
metadata:
  name: {{ include "rayfarm.fullname" . }}
  labels:
    {{- include "rayfarm.labels" . | nindent 4 }}
rules:
  # The custom resource it reconciles.
  - apiGroups: ["rayfarm.dev"]
    resources: ["renderjobs"]
    verbs: ["get", "list", "watch", "patch", "update"]
  # Phase, progress, allocation and conditions.
  - apiGroups: ["rayfarm.dev"]
    resources: ["renderjobs/status"]
    verbs: ["get", "patch", "update"]
  # The cleanup finalizer; also needed to set blockOwnerDeletion on owned objects.
  - apiGroups: ["rayfarm.dev"]
    resources: ["renderjobs/finalizers"]
    verbs: ["update"]
  # Redis shard StatefulSet and one worker Deployment per service; cleanup deletes them
  # as collections (by the job's label).
  - apiGroups: ["apps"]
    resources: ["deployments", "statefulsets"]
    verbs: ["get", "list", "watch", "create", "patch", "delete", "deletecollection"]
  # The shards' headless Service and the job's other Services.
  - apiGroups: [""]
    resources: ["services"]
    verbs: ["get", "list", "watch", "create", "patch", "delete"]
  # The per-job token Secret (created), and the user's storage Secret (read).
  - apiGroups: [""]
    resources: ["secrets"]
    verbs: ["get", "create", "patch", "delete"]
  # Worker pods, to notice failures (crash loops, OOM kills, unschedulable pods).
  - apiGroups: [""]
    resources: ["pods"]
    verbs: ["get", "list", "watch"]
  # Events on RenderJobs, through either Events API.
  - apiGroups: [""]
    resources: ["events"]
    verbs: ["create", "patch"]
  - apiGroups: ["events.k8s.io"]
    resources: ["events"]
    verbs: ["create", "patch"]
{{- end }}

{{- if .Values.rbac.create }}
{{- /*
Least privilege: exactly the verbs the operator uses (operator::platform::kubernetes::
API_VERBS lists its calls; operator/tests/chart.rs checks this role grants each, and the
real-cluster test checks the API server's audit log). With watchNamespaces empty it is a
ClusterRole (RenderJobs in every namespace); otherwise a Role in each watched namespace
and in the release namespace (rolebinding.yaml), so no Secret elsewhere is readable.
*/}}
{{- if not .Values.watchNamespaces }}
apiVersion: rbac.authorization.k8s.io/v1
kind: ClusterRole
metadata:
  name: {{ include "rayfarm.fullname" . }}
  labels:
    {{- include "rayfarm.labels" . | nindent 4 }}
rules:
  {{- include "rayfarm.rules" . | nindent 2 }}
{{- else }}
{{- range (include "rayfarm.roleNamespaces" . | fromJsonArray) }}
---
apiVersion: rbac.authorization.k8s.io/v1
kind: Role
metadata:
  name: {{ include "rayfarm.fullname" $ }}
  namespace: {{ . }}
  labels:
    {{- include "rayfarm.labels" $ | nindent 4 }}
rules:
  {{- include "rayfarm.rules" $ | nindent 2 }}
{{- end }}
{{- end }}
{{- end }}

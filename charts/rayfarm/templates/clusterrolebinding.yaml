{{- if .Values.rbac.create }}
{{- if not .Values.watchNamespaces }}
# Grants the operator's ServiceAccount the ClusterRole of clusterrole.yaml.
apiVersion: rbac.authorization.k8s.io/v1
kind: ClusterRoleBinding
metadata:
  name: {{ include "rayfarm.fullname" . }}
  labels:
    {{- include "rayfarm.labels" . | nindent 4 }}
roleRef:
  apiGroup: rbac.authorization.k8s.io
  kind: ClusterRole
  name: {{ include "rayfarm.fullname" . }}
subjects:
  - kind: ServiceAccount
    name: {{ include "rayfarm.serviceAccountName" . }}
    namespace: {{ .Release.Namespace }}
{{- else }}
{{- range (include "rayfarm.roleNamespaces" . | fromJsonArray) }}
---
# Grants the operator's ServiceAccount the Role of clusterrole.yaml in {{ . }}.
apiVersion: rbac.authorization.k8s.io/v1
kind: RoleBinding
metadata:
  name: {{ include "rayfarm.fullname" $ }}
  namespace: {{ . }}
  labels:
    {{- include "rayfarm.labels" $ | nindent 4 }}
roleRef:
  apiGroup: rbac.authorization.k8s.io
  kind: Role
  name: {{ include "rayfarm.fullname" $ }}
subjects:
  - kind: ServiceAccount
    name: {{ include "rayfarm.serviceAccountName" $ }}
    namespace: {{ $.Release.Namespace }}
{{- end }}
{{- end }}
{{- end }}

{{- if .Values.rbac.create }}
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
{{- end }}

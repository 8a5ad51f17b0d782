{{- if .Values.serviceAccount.create }}
# The identity of the operator; bound to the ClusterRole in clusterrolebinding.yaml.
apiVersion: v1
kind: ServiceAccount
metadata:
  name: {{ include "rayfarm.serviceAccountName" . }}
  namespace: {{ .Release.Namespace }}
  labels:
    {{- include "rayfarm.labels" . | nindent 4 }}
  {{- with .Values.serviceAccount.annotations }}
  annotations:
    {{- toYaml . | nindent 4 }}
  {{- end }}
{{- end }}

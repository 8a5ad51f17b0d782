{{- /*
One ConfigMap per dashboards/*.json file, labelled for Grafana's dashboard sidecar
(kube-prometheus-stack's Grafana loads ConfigMaps labelled grafana_dashboard=1).
*/ -}}
{{- if .Values.dashboards.enabled }}
{{- range $path, $_ := .Files.Glob "dashboards/*.json" }}
{{- $file := base $path }}
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: {{ printf "%s-dashboard-%s" (include "rayfarm.fullname" $) (trimSuffix ".json" $file) | trunc 63 | trimSuffix "-" }}
  namespace: {{ default $.Release.Namespace $.Values.dashboards.namespace }}
  labels:
    {{- include "rayfarm.labels" $ | nindent 4 }}
    {{- with $.Values.dashboards.labels }}
    {{- toYaml . | nindent 4 }}
    {{- end }}
data:
  {{ $file }}: |-
    {{- $.Files.Get $path | nindent 4 }}
{{- end }}
{{- end }}

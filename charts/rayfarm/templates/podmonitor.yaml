{{- if .Values.serviceMonitor.enabled }}
# Scrapes the worker pods the operator starts for RenderJobs, in every namespace. The
# operator labels them app.kubernetes.io/part-of=rayfarm and
# app.kubernetes.io/component=worker, and names their /metrics port "metrics". The
# relabelings give worker series the same renderjob="<namespace>/<name>" label that
# the operator puts on each orchestrator's series, and role="worker".
apiVersion: monitoring.coreos.com/v1
kind: PodMonitor
metadata:
  name: {{ include "rayfarm.fullname" . }}-workers
  namespace: {{ .Release.Namespace }}
  labels:
    {{- include "rayfarm.labels" . | nindent 4 }}
    {{- with .Values.serviceMonitor.labels }}
    {{- toYaml . | nindent 4 }}
    {{- end }}
spec:
  selector:
    matchLabels:
      app.kubernetes.io/part-of: rayfarm
      app.kubernetes.io/component: worker
  namespaceSelector:
    any: true
  podMetricsEndpoints:
    - port: metrics
      path: /metrics
      interval: {{ .Values.serviceMonitor.interval }}
      relabelings:
        - sourceLabels: [__meta_kubernetes_namespace, __meta_kubernetes_pod_label_rayfarm_dev_job]
          separator: /
          targetLabel: renderjob
        - targetLabel: role
          replacement: worker
{{- end }}

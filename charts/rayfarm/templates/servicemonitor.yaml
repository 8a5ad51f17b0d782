{{- if .Values.serviceMonitor.enabled }}
# Scrapes the operator, which also serves every orchestrator's metrics
# (rayfarm_queue_bags, rayfarm_workers, rayfarm_paths). The worker pods are scraped by
# the PodMonitor in podmonitor.yaml. Each orchestrator's series carry
# renderjob="<namespace>/<name>"; role="orchestrator" tells them from the
# workers' own counters (the dashboards count paths once, at the orchestrator).
apiVersion: monitoring.coreos.com/v1
kind: ServiceMonitor
metadata:
  name: {{ include "rayfarm.fullname" . }}
  namespace: {{ .Release.Namespace }}
  labels:
    {{- include "rayfarm.labels" . | nindent 4 }}
    {{- with .Values.serviceMonitor.labels }}
    {{- toYaml . | nindent 4 }}
    {{- end }}
spec:
  selector:
    matchLabels:
      {{- include "rayfarm.selectorLabels" . | nindent 6 }}
  namespaceSelector:
    matchNames:
      - {{ .Release.Namespace }}
  endpoints:
    - port: metrics
      path: /metrics
      interval: {{ .Values.serviceMonitor.interval }}
      # The orchestrators' series carry their own `service` (the ray service, e.g.
      # trace[0]) and `renderjob` labels: they must win over the target's `service`
      # (the operator's Service name), or the by-service panels collapse to one line.
      honorLabels: true
      relabelings:
        - targetLabel: role
          replacement: orchestrator
{{- end }}

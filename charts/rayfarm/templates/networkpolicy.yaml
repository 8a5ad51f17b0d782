{{- if .Values.networkPolicy.enabled }}
# Ingress of the operator pod: the orchestrators' gRPC ports (grpcPortBase upwards, one
# per running job) only from rayfarm worker pods of any namespace, and the metrics port
# (Prometheus, the kubelet's probes) from anywhere. Egress is not limited: the operator
# talks to the API server, to S3 and to the Redis shards.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: {{ include "rayfarm.fullname" . }}
  namespace: {{ .Release.Namespace }}
  labels:
    {{- include "rayfarm.labels" . | nindent 4 }}
spec:
  podSelector:
    matchLabels:
      {{- include "rayfarm.selectorLabels" . | nindent 6 }}
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - namespaceSelector: {}
          podSelector:
            matchLabels:
              app.kubernetes.io/part-of: rayfarm
              app.kubernetes.io/component: worker
      ports:
        - protocol: TCP
          port: {{ .Values.grpcPortBase }}
          endPort: {{ add .Values.grpcPortBase 1023 }}
    - ports:
        - protocol: TCP
          port: {{ .Values.metrics.port }}
{{- end }}

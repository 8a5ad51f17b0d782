# The operator's Service. Prometheus scrapes "metrics"; "grpc" is the base port of the
# orchestrators' gRPC servers (grpcPortBase), which the workers dial.
apiVersion: v1
kind: Service
metadata:
  name: {{ include "rayfarm.fullname" . }}
  namespace: {{ .Release.Namespace }}
  labels:
    {{- include "rayfarm.labels" . | nindent 4 }}
spec:
  type: ClusterIP
  selector:
    {{- include "rayfarm.selectorLabels" . | nindent 4 }}
  ports:
    - name: metrics
      port: {{ .Values.metrics.port }}
      targetPort: metrics
      protocol: TCP
    - name: grpc
      port: {{ .Values.grpcPortBase }}
      targetPort: grpc
      protocol: TCP

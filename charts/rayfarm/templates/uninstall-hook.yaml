{{- if .Values.cleanupOnUninstall }}
# helm uninstall: before the operator goes, delete every RenderJob it watches and wait
# until the (still running) operator has stopped each job and removed its finalizer.
# Runs as the operator's ServiceAccount (its role may list and delete RenderJobs).
apiVersion: batch/v1
kind: Job
metadata:
  name: {{ include "rayfarm.fullname" . }}-drain
  namespace: {{ .Release.Namespace }}
  labels:
    {{- include "rayfarm.labels" . | nindent 4 }}
  annotations:
    helm.sh/hook: pre-delete
    helm.sh/hook-delete-policy: before-hook-creation,hook-succeeded
spec:
  backoffLimit: 2
  activeDeadlineSeconds: 600
  template:
    metadata:
      labels:
        {{- include "rayfarm.labels" . | nindent 8 }}
    spec:
      restartPolicy: Never
      serviceAccountName: {{ include "rayfarm.serviceAccountName" . }}
      {{- with .Values.imagePullSecrets }}
      imagePullSecrets:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      securityContext:
        {{- toYaml .Values.podSecurityContext | nindent 8 }}
      containers:
        - name: drain
          image: {{ include "rayfarm.image" (list . .Values.image.operator) | quote }}
          imagePullPolicy: {{ .Values.image.operator.pullPolicy }}
          args: ["drain", "--timeout", "300"]
          env:
            - name: RAYFARM_WATCH_NAMESPACES
              value: {{ join "," .Values.watchNamespaces | quote }}
            - name: RUST_LOG
              value: {{ .Values.logLevel | quote }}
          securityContext:
            {{- toYaml .Values.securityContext | nindent 12 }}
      {{- with .Values.nodeSelector }}
      nodeSelector:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- with .Values.tolerations }}
      tolerations:
        {{- toYaml . | nindent 8 }}
      {{- end }}
{{- end }}

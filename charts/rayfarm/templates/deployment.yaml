{{- /*
The operator: the RenderJob controller, and the orchestrator (gRPC) of every running
job. Its replicas elect a leader over a Lease: only the leader reconciles and serves
orchestrators (the orchestrator Services select the pod it labels); another takes over
within seconds when it dies, or at once when it steps down on SIGTERM, and continues
every render from the journal on the job's shards. A rolling upgrade starts the new pod
before the old one stops, so the handover is that step-down.
*/ -}}
apiVersion: apps/v1
kind: Deployment
metadata:
  name: {{ include "rayfarm.fullname" . }}
  namespace: {{ .Release.Namespace }}
  labels:
    {{- include "rayfarm.labels" . | nindent 4 }}
spec:
  replicas: {{ .Values.replicas }}
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  selector:
    matchLabels:
      {{- include "rayfarm.selectorLabels" . | nindent 6 }}
  template:
    metadata:
      labels:
        {{- include "rayfarm.labels" . | nindent 8 }}
      {{- with .Values.podAnnotations }}
      annotations:
        {{- toYaml . | nindent 8 }}
      {{- end }}
    spec:
      serviceAccountName: {{ include "rayfarm.serviceAccountName" . }}
      automountServiceAccountToken: true
      {{- with .Values.imagePullSecrets }}
      imagePullSecrets:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      securityContext:
        {{- toYaml .Values.podSecurityContext | nindent 8 }}
      containers:
        - name: operator
          image: {{ include "rayfarm.image" (list . .Values.image.operator) | quote }}
          imagePullPolicy: {{ .Values.image.operator.pullPolicy }}
          # The image's entrypoint is the rayfarm-operator binary.
          args:
            - run
            - --metrics-addr
            - "[::]:{{ .Values.metrics.port }}"
            - --grpc-port-base
            - {{ .Values.grpcPortBase | quote }}
          env:
            # Images of the pods the operator creates for each RenderJob (a RenderJob's
            # spec.images overrides them).
            - name: RAYFARM_WORKER_IMAGE
              value: {{ include "rayfarm.image" (list . .Values.image.worker) | quote }}
            - name: RAYFARM_WORKER_IMAGE_PULL_POLICY
              value: {{ .Values.image.worker.pullPolicy | quote }}
            - name: RAYFARM_CLI_IMAGE
              value: {{ include "rayfarm.image" (list . .Values.image.cli) | quote }}
            - name: RAYFARM_CLI_IMAGE_PULL_POLICY
              value: {{ .Values.image.cli.pullPolicy | quote }}
            - name: RAYFARM_REDIS_IMAGE
              value: {{ include "rayfarm.image" (list . .Values.image.redis) | quote }}
            - name: RAYFARM_REDIS_IMAGE_PULL_POLICY
              value: {{ .Values.image.redis.pullPolicy | quote }}
            # Pull secrets of the worker and Redis pods (names, comma-separated).
            - name: RAYFARM_IMAGE_PULL_SECRETS
              value: {{ include "rayfarm.pullSecretNames" . | quote }}
            # Namespaces to watch (empty: all).
            - name: RAYFARM_WATCH_NAMESPACES
              value: {{ join "," .Values.watchNamespaces | quote }}
            # The operator's namespace, and its pod name (the reporting instance of
            # the Events it records).
            - name: RAYFARM_NAMESPACE
              valueFrom:
                fieldRef:
                  fieldPath: metadata.namespace
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
            # The Lease the replicas elect their leader over (in the operator's namespace).
            - name: RAYFARM_LEADER_LEASE
              value: {{ include "rayfarm.fullname" . }}
            # The operator's memory limit: a RenderJob whose image would not fit in it
            # when it is assembled is refused up front (without a limit: the node's
            # allocatable memory).
            - name: RAYFARM_MEMORY_LIMIT
              valueFrom:
                resourceFieldRef:
                  containerName: operator
                  resource: limits.memory
            # Log filter and format of the tracing subscriber (rayfarm-telemetry).
            - name: RUST_LOG
              value: {{ .Values.logLevel | quote }}
            - name: RAYFARM_LOG_FORMAT
              value: {{ .Values.logFormat | quote }}
          ports:
            - name: metrics
              containerPort: {{ .Values.metrics.port }}
              protocol: TCP
            - name: grpc
              containerPort: {{ .Values.grpcPortBase }}
              protocol: TCP
          # /metrics is served by the same runtime as the controller: if it stops
          # answering, the process is wedged.
          livenessProbe:
            httpGet:
              path: /metrics
              port: metrics
            initialDelaySeconds: 10
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 3
          readinessProbe:
            httpGet:
              path: /metrics
              port: metrics
            initialDelaySeconds: 2
            periodSeconds: 10
            timeoutSeconds: 5
          resources:
            {{- toYaml .Values.resources | nindent 12 }}
          securityContext:
            {{- toYaml .Values.securityContext | nindent 12 }}
          volumeMounts:
            # The root filesystem is read-only; /tmp is scratch (outputs are encoded in
            # memory and written to the store directly).
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
      {{- with .Values.nodeSelector }}
      nodeSelector:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- with .Values.affinity }}
      affinity:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- with .Values.tolerations }}
      tolerations:
        {{- toYaml . | nindent 8 }}
      {{- end }}

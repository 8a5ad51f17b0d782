# A throwaway S3 server for the end-to-end run: single-replica MinIO on an emptyDir, and a
# Job that creates the buckets the e2e uses (scenes, renders). Applied by e2e/run.sh in
# the test namespace; in-cluster clients reach it at http://minio:9000.
# Not for production: the data is lost when the pod goes, and the credentials are fixed.
apiVersion: v1
kind: Secret
metadata:
  name: minio-root
  labels:
    app.kubernetes.io/name: minio
    app.kubernetes.io/part-of: rayfarm-e2e
type: Opaque
stringData:
  MINIO_ROOT_USER: rayfarm
  MINIO_ROOT_PASSWORD: rayfarm-e2e-password
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: minio
  labels:
    app.kubernetes.io/name: minio
    app.kubernetes.io/part-of: rayfarm-e2e
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: minio
  template:
    metadata:
      labels:
        app.kubernetes.io/name: minio
        app.kubernetes.io/part-of: rayfarm-e2e
    spec:
      containers:
        - name: minio
          image: quay.io/minio/minio:RELEASE.2025-09-07T16-13-09Z
          args: ["server", "/data", "--address", ":9000"]
          envFrom:
            - secretRef:
                name: minio-root
          ports:
            - name: s3
              containerPort: 9000
          readinessProbe:
            httpGet:
              path: /minio/health/ready
              port: s3
            periodSeconds: 5
          livenessProbe:
            httpGet:
              path: /minio/health/live
              port: s3
            initialDelaySeconds: 10
            periodSeconds: 20
          resources:
            requests:
              cpu: 100m
              memory: 256Mi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          emptyDir: {}
---
apiVersion: v1
kind: Service
metadata:
  name: minio
  labels:
    app.kubernetes.io/name: minio
    app.kubernetes.io/part-of: rayfarm-e2e
spec:
  selector:
    app.kubernetes.io/name: minio
  ports:
    - name: s3
      port: 9000
      targetPort: s3
---
# Creates the buckets; retried (backoffLimit) until MinIO answers. The mc image's
# entrypoint is `mc`; MC_HOST_<alias> configures the alias without a config file.
apiVersion: batch/v1
kind: Job
metadata:
  name: minio-buckets
  labels:
    app.kubernetes.io/name: minio-buckets
    app.kubernetes.io/part-of: rayfarm-e2e
spec:
  backoffLimit: 10
  template:
    metadata:
      labels:
        app.kubernetes.io/name: minio-buckets
        app.kubernetes.io/part-of: rayfarm-e2e
    spec:
      restartPolicy: OnFailure
      containers:
        - name: mc
          image: quay.io/minio/mc:RELEASE.2025-08-13T08-35-41Z
          args: ["mb", "--ignore-existing", "e2e/scenes", "e2e/renders"]
          env:
            - name: MINIO_ROOT_USER
              valueFrom:
                secretKeyRef:
                  name: minio-root
                  key: MINIO_ROOT_USER
            - name: MINIO_ROOT_PASSWORD
              valueFrom:
                secretKeyRef:
                  name: minio-root
                  key: MINIO_ROOT_PASSWORD
            # $(VAR) is expanded by Kubernetes from the variables above.
            - name: MC_HOST_e2e
              value: "http://$(MINIO_ROOT_USER):$(MINIO_ROOT_PASSWORD)@minio:9000"
            - name: MC_CONFIG_DIR
              value: /tmp/mc

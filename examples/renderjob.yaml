# A RenderJob for the bundled subdiv-gallery scene, small enough for a laptop's kind
# cluster (this is what e2e/run.sh renders).
#
# First prepare the scene into S3 (rayfarm prepare writes manifest.json and the blobs):
#   rayfarm prepare examples/subdiv-gallery/scene.pbrt --out s3://scenes/gallery
# and create the Secret named in storageSecretRef, with AWS_ACCESS_KEY_ID,
# AWS_SECRET_ACCESS_KEY, AWS_REGION and (for MinIO and other S3-compatible servers)
# AWS_ENDPOINT_URL. Then:
#   kubectl apply -f examples/renderjob.yaml
#   kubectl get rj -w
apiVersion: rayfarm.dev/v1alpha1
kind: RenderJob
metadata:
  name: gallery
spec:
  # The prepared scene: its manifest.json, or the prefix that holds it.
  scene: s3://scenes/gallery/manifest.json
  # Where the EXR (linear) and PNG (sRGB) go.
  output: s3://renders/gallery/
  # Overrides the scene's Film resolution.
  resolution:
    width: 320
    height: 200
  samplesPerPixel: 16
  maxDepth: 5
  # Total worker budget, shared among the services in proportion to their measured work.
  workers: 8
  # Resources of each worker pod.
  workerResources:
    cpu: "1"
    memory: 1Gi
  # One Redis ray-queue shard per 4 workers.
  rayQueue:
    workersPerShard: 4
  # The profiling pass that measures each service's work before the workers are sized.
  profiling:
    width: 160
    height: 100
    samplesPerPixel: 1
  # Optional: stop early, watch it render, or only plan it.
  #   stop: {timeLimit: 10m}     # the image of the samples reached (status.samplesPerPixel)
  #   preview: {every: 30s}      # preview.png under output (status.previewUrl)
  #   plan: true                 # profile, then the forecast in status.plan; nothing rendered
  # Secret with the S3 credentials (AWS_* keys), in the RenderJob's namespace.
  storageSecretRef:
    name: rayfarm-s3

# GPU workers (cuda_ad_rgb, one NVIDIA GPU each; needs the NVIDIA device plugin). Off by default
# (0 replicas): scale it, or give it a ScaledObject like keda.yaml's.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: pssfarm-worker-gpu
  labels: {app.kubernetes.io/name: pssfarm-worker-gpu, app.kubernetes.io/part-of: pssfarm}
spec:
  replicas: 0
  selector:
    matchLabels: {app.kubernetes.io/name: pssfarm-worker-gpu}
  template:
    metadata:
      labels: {app.kubernetes.io/name: pssfarm-worker-gpu, app.kubernetes.io/part-of: pssfarm}
    spec:
      terminationGracePeriodSeconds: 60
      containers:
        - name: worker
          image: pssfarm:latest
          args: ["worker", "--grace", "50"]
          env:
            - name: REDIS_PASSWORD
              valueFrom: {secretKeyRef: {name: pssfarm-secrets, key: redis-password}}
            - {name: PSSFARM_REDIS_URL, value: "redis://:$(REDIS_PASSWORD)@pssfarm-redis:6379/0"}
            - {name: PSSFARM_VARIANT, value: cuda_ad_rgb}
            - {name: PSSFARM_DATA_DIR, value: /cache}
            - {name: PSSFARM_LOG_FORMAT, value: json}
            # OptiX, which Mitsuba's cuda variants trace with, is a driver library of the graphics capability.
            - {name: NVIDIA_DRIVER_CAPABILITIES, value: "compute,utility,graphics"}
          resources:
            requests: {cpu: "2", memory: 8Gi}
            limits: {nvidia.com/gpu: 1, memory: 16Gi}
          volumeMounts:
            - {name: cache, mountPath: /cache}
      volumes:
        - name: cache
          emptyDir: {sizeLimit: 10Gi}

# CPU workers (llvm_ad_rgb, all the pod's cores). KEDA scales this Deployment on the task streams'
# backlog (keda.yaml); a stopping pod finishes its tile within --grace or hands it back.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: pssfarm-worker
  labels: {app.kubernetes.io/name: pssfarm-worker, app.kubernetes.io/part-of: pssfarm}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: pssfarm-worker}
  template:
    metadata:
      labels: {app.kubernetes.io/name: pssfarm-worker, app.kubernetes.io/part-of: pssfarm}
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
            - {name: PSSFARM_VARIANT, value: llvm_ad_rgb}
            - {name: PSSFARM_WORKER_THREADS, value: "0"}
            - {name: PSSFARM_DATA_DIR, value: /cache}
            - {name: PSSFARM_LOG_FORMAT, value: json}
          resources:
            requests: {cpu: "4", memory: 8Gi}
            limits: {memory: 16Gi}
          volumeMounts:
            - {name: cache, mountPath: /cache}   # the worker's scene cache: scenes come through Redis
      volumes:
        - name: cache
          emptyDir: {sizeLimit: 10Gi}

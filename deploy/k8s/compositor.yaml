# Assembles finished frames into EXRs and statistics on the shared data volume.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: pssfarm-compositor
  labels: {app.kubernetes.io/name: pssfarm-compositor, app.kubernetes.io/part-of: pssfarm}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: pssfarm-compositor}
  template:
    metadata:
      labels: {app.kubernetes.io/name: pssfarm-compositor, app.kubernetes.io/part-of: pssfarm}
    spec:
      containers:
        - name: compositor
          image: pssfarm:latest
          args: ["compositor"]
          env:
            - name: REDIS_PASSWORD
              valueFrom: {secretKeyRef: {name: pssfarm-secrets, key: redis-password}}
            - {name: PSSFARM_REDIS_URL, value: "redis://:$(REDIS_PASSWORD)@pssfarm-redis:6379/0"}
            - {name: PSSFARM_DATA_DIR, value: /data}
            - {name: PSSFARM_LOG_FORMAT, value: json}
          resources:
            requests: {cpu: "1", memory: 2Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: pssfarm-data}

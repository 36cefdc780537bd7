# Redis with persistence (append-only file on a volume) and a password; it never evicts farm keys.
apiVersion: v1
kind: Service
metadata:
  name: pssfarm-redis
  labels: {app.kubernetes.io/name: pssfarm-redis, app.kubernetes.io/part-of: pssfarm}
spec:
  selector: {app.kubernetes.io/name: pssfarm-redis}
  ports:
    - {name: redis, port: 6379, targetPort: 6379}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: pssfarm-redis
  labels: {app.kubernetes.io/name: pssfarm-redis, app.kubernetes.io/part-of: pssfarm}
spec:
  serviceName: pssfarm-redis
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: pssfarm-redis}
  template:
    metadata:
      labels: {app.kubernetes.io/name: pssfarm-redis, app.kubernetes.io/part-of: pssfarm}
    spec:
      containers:
        - name: redis
          image: redis:7-bookworm
          args: ["--appendonly", "yes", "--appendfsync", "everysec", "--save", "",
                 "--maxmemory-policy", "noeviction", "--requirepass", "$(REDIS_PASSWORD)"]
          env:
            - name: REDIS_PASSWORD
              valueFrom: {secretKeyRef: {name: pssfarm-secrets, key: redis-password}}
          ports:
            - {name: redis, containerPort: 6379}
          readinessProbe:
            exec:
              command: ["sh", "-c", "redis-cli -a \"$REDIS_PASSWORD\" --no-auth-warning ping | grep -q PONG"]
            periodSeconds: 5
          resources:
            requests: {cpu: 250m, memory: 1Gi}
          volumeMounts:
            - {name: redis-data, mountPath: /data}
  volumeClaimTemplates:
    - metadata:
        name: redis-data
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests: {storage: 20Gi}

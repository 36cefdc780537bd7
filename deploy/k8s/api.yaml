# The HTTP API (jobs, frames, events, metrics), behind a ClusterIP Service: expose it through your
# own ingress with TLS. Its bearer token comes from the secret.
apiVersion: v1
kind: Service
metadata:
  name: pssfarm-api
  labels: {app.kubernetes.io/name: pssfarm-api, app.kubernetes.io/part-of: pssfarm}
spec:
  selector: {app.kubernetes.io/name: pssfarm-api}
  ports:
    - {name: http, port: 8000, targetPort: 8000}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: pssfarm-api
  labels: {app.kubernetes.io/name: pssfarm-api, app.kubernetes.io/part-of: pssfarm}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: pssfarm-api}
  template:
    metadata:
      labels: {app.kubernetes.io/name: pssfarm-api, app.kubernetes.io/part-of: pssfarm}
    spec:
      containers:
        - name: api
          image: pssfarm:latest
          args: ["api"]
          env:
            - name: REDIS_PASSWORD
              valueFrom: {secretKeyRef: {name: pssfarm-secrets, key: redis-password}}
            - {name: PSSFARM_REDIS_URL, value: "redis://:$(REDIS_PASSWORD)@pssfarm-redis:6379/0"}
            - name: PSSFARM_API_TOKEN
              valueFrom: {secretKeyRef: {name: pssfarm-secrets, key: api-token}}
            - {name: PSSFARM_API_HOST, value: "0.0.0.0"}
            - {name: PSSFARM_API_PORT, value: "8000"}
            - {name: PSSFARM_DATA_DIR, value: /data}
            - {name: PSSFARM_LOG_FORMAT, value: json}
          ports:
            - {name: http, containerPort: 8000}
          readinessProbe:
            httpGet: {path: /healthz, port: 8000}
            periodSeconds: 10
          livenessProbe:
            httpGet: {path: /healthz, port: 8000}
            periodSeconds: 20
            failureThreshold: 6
          resources:
            requests: {cpu: 500m, memory: 1Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: pssfarm-data}

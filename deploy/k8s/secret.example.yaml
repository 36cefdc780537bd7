# The farm's secrets. Copy, fill in, and apply before the rest (never commit the filled copy):
#   kubectl create secret generic pssfarm-secrets \
#     --from-literal=api-token=$(openssl rand -hex 24) --from-literal=redis-password=$(openssl rand -hex 24)
apiVersion: v1
kind: Secret
metadata:
  name: pssfarm-secrets
  labels: {app.kubernetes.io/part-of: pssfarm}
type: Opaque
stringData:
  api-token: CHANGE-ME
  redis-password: CHANGE-ME

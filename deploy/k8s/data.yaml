# The frames: the compositor writes them, the API serves them (both mount this volume).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: pssfarm-data
  labels: {app.kubernetes.io/part-of: pssfarm}
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests: {storage: 100Gi}

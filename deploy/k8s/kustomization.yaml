# kubectl apply -k deploy/k8s   (after the secret: see secret.example.yaml, and KEDA for keda.yaml)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - redis.yaml
  - data.yaml
  - api.yaml
  - compositor.yaml
  - worker.yaml
  - worker-gpu.yaml
  - keda.yaml

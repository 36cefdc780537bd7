# KEDA scales the CPU workers on the task streams' backlog: one redis-streams trigger per priority
# lane (services/keys.py: pssfarm:tasks:<lane>, consumer group "workers"), on the group's lag (tile
# tasks not yet delivered to any worker; Redis 7+), so an idle farm scales to zero and a queued job
# wakes it. Needs KEDA 2.12+ in the cluster.
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: pssfarm-worker
  labels: {app.kubernetes.io/part-of: pssfarm}
spec:
  scaleTargetRef:
    name: pssfarm-worker
  minReplicaCount: 0
  maxReplicaCount: 32
  cooldownPeriod: 300       # a frame's tiles come in bursts: do not scale down between them
  triggers:
    - type: redis-streams
      metadata:
        address: pssfarm-redis:6379
        passwordFromEnv: REDIS_PASSWORD
        stream: "pssfarm:tasks:high"
        consumerGroup: workers
        lagCount: "4"        # tiles waiting per worker
        activationLagCount: "0"
    - type: redis-streams
      metadata:
        address: pssfarm-redis:6379
        passwordFromEnv: REDIS_PASSWORD
        stream: "pssfarm:tasks:normal"
        consumerGroup: workers
        lagCount: "4"
        activationLagCount: "0"
    - type: redis-streams
      metadata:
        address: pssfarm-redis:6379
        passwordFromEnv: REDIS_PASSWORD
        stream: "pssfarm:tasks:low"
        consumerGroup: workers
        lagCount: "4"
        activationLagCount: "0"

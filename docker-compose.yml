# pssfarm as containers: Redis (AOF), the API, a compositor and N workers.
#   PSSFARM_API_TOKEN=$(openssl rand -hex 24) docker compose up --build --scale worker=4
# Workers on other machines need only the image and PSSFARM_REDIS_URL pointing at this Redis
# (publish its port on a private network first; it has no password here).
name: pssfarm

x-farm-env: &farm-env
  PSSFARM_REDIS_URL: redis://redis:6379/0
  PSSFARM_TASK_IDLE_TIMEOUT_S: ${PSSFARM_TASK_IDLE_TIMEOUT_S:-60}
  PSSFARM_MAX_ATTEMPTS: ${PSSFARM_MAX_ATTEMPTS:-3}

x-farm: &farm
  build: .
  image: pssfarm:latest
  restart: unless-stopped
  depends_on:
    redis:
      condition: service_healthy

# A process that can reach Redis is healthy (the compositor and workers serve no HTTP).
x-redis-healthcheck: &redis-healthcheck
  test: ["CMD", "python", "-c", "import os, redis; redis.Redis.from_url(os.environ['PSSFARM_REDIS_URL']).ping()"]
  interval: 10s
  timeout: 5s
  retries: 5
  start_period: 20s

services:
  redis:
    image: redis:7-bookworm
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec", "--save", "",
              "--maxmemory-policy", "noeviction"]  # Redis's default, explicit: never evict farm keys
    volumes:
      - redis-data:/data
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10

  api:
    <<: *farm
    command: ["api"]
    environment:
      <<: *farm-env
      PSSFARM_API_TOKEN: ${PSSFARM_API_TOKEN:?Variable not set}
      PSSFARM_API_HOST: 0.0.0.0   # inside the container; the host publishes it on loopback only
      PSSFARM_API_PORT: "8000"
    ports:
      - "127.0.0.1:${PSSFARM_API_PORT:-8000}:8000"
    volumes:
      - farm-data:/data
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 20s

  compositor:
    <<: *farm
    command: ["compositor"]
    environment:
      <<: *farm-env
    volumes:
      - farm-data:/data   # writes the frames the API serves
    healthcheck: *redis-healthcheck
    depends_on:
      redis:
        condition: service_healthy
      api:
        condition: service_healthy

  worker:
    <<: *farm
    command: ["worker", "--grace", "50"]
    environment:
      <<: *farm-env
      PSSFARM_WORKER_THREADS: ${PSSFARM_WORKER_THREADS:-0}
      PSSFARM_VARIANT: ${PSSFARM_VARIANT:-llvm_ad_rgb}
    # SIGTERM: the worker finishes its tile if it can within --grace, else hands it back.
    stop_grace_period: 60s
    healthcheck: *redis-healthcheck
    deploy:
      replicas: ${PSSFARM_WORKERS:-1}

  # GPU workers (cuda_ad_rgb, one NVIDIA GPU each; the NVIDIA Container Toolkit on the host). Off
  # unless asked for: docker compose --profile gpu up --scale worker-gpu=2
  worker-gpu:
    <<: *farm
    profiles: ["gpu"]
    command: ["worker", "--grace", "50"]
    environment:
      <<: *farm-env
      PSSFARM_VARIANT: cuda_ad_rgb
      # OptiX, which Mitsuba's cuda variants trace with, is a driver library of the graphics capability.
      NVIDIA_DRIVER_CAPABILITIES: compute,utility,graphics
    stop_grace_period: 60s
    healthcheck: *redis-healthcheck
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

volumes:
  redis-data:
  farm-data:

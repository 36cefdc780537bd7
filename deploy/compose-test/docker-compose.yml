# The farm's containers on the host's network only (`make compose-test`, tests/compose/): every
# server listens on 127.0.0.1, at ports the test picks; no container or bridge address is used.
# The same image and processes as ../../docker-compose.yml; Redis comes from the locally made base
# image (make-base-image.sh), which has redis-server. Run by docker-compose 1.29 (Debian 12).
version: "3.8"

x-farm-env: &farm-env
  PSSFARM_REDIS_URL: redis://127.0.0.1:${PSSFARM_REDIS_PORT:?}/0
  PSSFARM_TASK_IDLE_TIMEOUT_S: ${PSSFARM_TASK_IDLE_TIMEOUT_S:-10}
  PSSFARM_MAX_ATTEMPTS: "3"
  PSSFARM_API_HOST: 127.0.0.1
  PSSFARM_API_PORT: ${PSSFARM_API_PORT:?}
  PSSFARM_API_TOKEN: ${PSSFARM_API_TOKEN:?}
  PSSFARM_WORKER_THREADS: "1"

services:
  redis:
    image: ${PSSFARM_BASE_IMAGE:-pssfarm-base:bookworm}
    network_mode: host
    command: ["redis-server", "--bind", "127.0.0.1", "--port", "${PSSFARM_REDIS_PORT:?}", "--appendonly", "yes",
              "--save", "", "--maxmemory-policy", "noeviction", "--dir", "/var/lib/redis"]
    volumes:
      - redis-data:/var/lib/redis

  api:
    image: ${PSSFARM_IMAGE:-pssfarm:compose-test}
    network_mode: host
    command: ["api"]
    environment: *farm-env
    volumes:
      - farm-data:/data
    depends_on: [redis]

  compositor:
    image: ${PSSFARM_IMAGE:-pssfarm:compose-test}
    network_mode: host
    command: ["compositor"]
    environment: *farm-env
    volumes:
      - farm-data:/data
    depends_on: [redis]

  worker:
    image: ${PSSFARM_IMAGE:-pssfarm:compose-test}
    network_mode: host
    command: ["worker", "--grace", "20"]
    environment: *farm-env
    stop_grace_period: 30s
    depends_on: [redis]

volumes:
  redis-data:
  farm-data:

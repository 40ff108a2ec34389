# The service as a lab deploys it: two API replicas sharing their jobs through PostgreSQL and
# their files through one volume, jobs run on a Dask scheduler and two workers. From the
# repository root:
#   POSTGRES_PASSWORD=… docker compose -f docker/compose.yaml up -d --build
# (Debian's docker-compose takes the same arguments), then http://127.0.0.1:8000/ and
# http://127.0.0.1:8001/ (the page; /docs the API), behind any load balancer. More workers:
#   docker compose -f docker/compose.yaml up -d --scale worker=4
# tests/test_compose.py brings this very file up. MAHF_PYTHON_BASE and MAHF_DEBIAN_BASE pick
# the images the two builds start from (the tests' own, where none can be pulled).
x-mahf: &mahf
  build:
    context: ..
    dockerfile: docker/Dockerfile
    args:
      BASE: ${MAHF_PYTHON_BASE:-python:3.11-slim}
  image: mahf-service
  restart: unless-stopped
  networks: [backend]

x-api: &api
  <<: *mahf
  networks: [backend, front]
  volumes:
    - mahf-data:/data
  depends_on:
    postgres:
      condition: service_healthy
    scheduler:
      condition: service_started

x-api-environment: &api-environment
  MAHF_DATABASE_URL: postgresql://mahf:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@postgres:5432/mahf
  MAHF_SCHEDULER: tcp://scheduler:8786
  MAHF_MEMORY_LIMIT_MB: "6144"
  MAHF_RESULT_TTL_S: "604800"
  MAHF_LEASE_S: ${MAHF_LEASE_S:-30}
  MAHF_HEARTBEAT_S: ${MAHF_HEARTBEAT_S:-5}

services:
  postgres:
    build:
      context: ..
      dockerfile: docker/postgres.Dockerfile
      args:
        BASE: ${MAHF_DEBIAN_BASE:-debian:bookworm-slim}
    image: mahf-postgres
    restart: unless-stopped
    environment:
      POSTGRES_USER: mahf
      POSTGRES_DB: mahf
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
    volumes:
      - mahf-postgres:/var/lib/postgresql/data
    networks: [backend]

  scheduler:
    <<: *mahf
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
    healthcheck:
      disable: true

  worker:
    <<: *mahf
    # one job at a time per worker, which uses the container's cores for its patches
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--no-dashboard",
              "--local-directory", "/tmp/dask"]
    depends_on: [scheduler]
    scale: 2
    healthcheck:
      disable: true

  api1:
    <<: *api
    command: ["mahf-service", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
    ports:
      - "127.0.0.1:${MAHF_API1_PORT:-8000}:8000"
    environment:
      <<: *api-environment
      MAHF_REPLICA_ID: api1

  api2:
    <<: *api
    command: ["mahf-service", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
    ports:
      - "127.0.0.1:${MAHF_API2_PORT:-8001}:8000"
    environment:
      <<: *api-environment
      MAHF_REPLICA_ID: api2

networks:
  # the database, the scheduler and the workers are reached from the API replicas only
  backend:
    internal: true
  front: {}

volumes:
  mahf-data:
  mahf-postgres:

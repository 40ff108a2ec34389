# The service with its jobs on a Dask cluster: a scheduler, two workers and the service, from
# one image. From the repository root:
#   docker compose -f docker/compose.yaml up --build
# then http://127.0.0.1:8000/ (the page), /docs (the API). More workers:
#   docker compose -f docker/compose.yaml up --scale worker=4
# tests/test_compose.py runs these very commands and settings as local processes.
x-image: &image
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: mahf-service
  restart: unless-stopped

services:
  scheduler:
    <<: *image
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
    healthcheck:
      disable: true

  worker:
    <<: *image
    # one job at a time per worker, which uses the container's cores for its patches
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--no-dashboard",
              "--local-directory", "/tmp/dask"]
    depends_on: [scheduler]
    deploy:
      replicas: 2
    healthcheck:
      disable: true

  mahf:
    <<: *image
    command: ["mahf-service", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - mahf-data:/data
    environment:
      MAHF_SCHEDULER: "tcp://scheduler:8786"
      MAHF_WORKERS: "2"
      MAHF_MEMORY_LIMIT_MB: "6144"
      MAHF_RESULT_TTL_S: "604800"
    depends_on: [scheduler, worker]

volumes:
  mahf-data:

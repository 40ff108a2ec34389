# docker compose -f docker/compose.yaml up --build
services:
  mahf:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - mahf-data:/data
    environment:
      MAHF_WORKERS: "2"
      MAHF_MEMORY_LIMIT_MB: "6144"
      MAHF_RESULT_TTL_S: "604800"
    restart: unless-stopped
volumes:
  mahf-data:

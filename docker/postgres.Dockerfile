# PostgreSQL from Debian's own package, for compose.yaml's job database (any PostgreSQL 12 or
# newer serves as well: the official postgres image, or a managed server). Build from the
# repository root:
#   docker build -f docker/postgres.Dockerfile -t mahf-postgres .
ARG BASE=debian:bookworm-slim
FROM ${BASE}
RUN apt-get update \
 && apt-get install -y --no-install-recommends postgresql \
 && rm -rf /var/lib/apt/lists/* \
 && mkdir -p /var/lib/postgresql/data && chown postgres:postgres /var/lib/postgresql/data
COPY docker/postgres-entrypoint.sh /usr/local/bin/postgres-entrypoint
ENV PGDATA=/var/lib/postgresql/data
VOLUME ["/var/lib/postgresql/data"]
USER postgres
EXPOSE 5432
HEALTHCHECK --interval=5s --timeout=5s --start-period=30s --retries=5 \
  CMD pg_isready -h 127.0.0.1 -p 5432 -U "${POSTGRES_USER:-mahf}" -d "${POSTGRES_DB:-mahf}"
ENTRYPOINT ["postgres-entrypoint"]

#!/bin/sh
# First start: a cluster in $PGDATA whose superuser is $POSTGRES_USER (password
# $POSTGRES_PASSWORD, required), a database $POSTGRES_DB, and password logins over the
# network. Then, every start: the server in the foreground.
set -eu
BIN=$(ls -d /usr/lib/postgresql/*/bin | sort -V | tail -n 1)
USER_NAME=${POSTGRES_USER:-mahf}
DATABASE=${POSTGRES_DB:-mahf}
if [ ! -s "$PGDATA/PG_VERSION" ]; then
    if [ -z "${POSTGRES_PASSWORD:-}" ]; then
        echo "postgres-entrypoint: set POSTGRES_PASSWORD" >&2
        exit 1
    fi
    secret=$(mktemp)
    printf '%s\n' "$POSTGRES_PASSWORD" > "$secret"
    "$BIN/initdb" -D "$PGDATA" -U "$USER_NAME" --pwfile="$secret" -E UTF8 \
        --auth-local=trust --auth-host=scram-sha-256
    rm -f "$secret"
    echo "host all all 0.0.0.0/0 scram-sha-256" >> "$PGDATA/pg_hba.conf"
    echo "CREATE DATABASE \"$DATABASE\";" | "$BIN/postgres" --single -D "$PGDATA" postgres \
        > /dev/null
fi
exec "$BIN/postgres" -D "$PGDATA" -c listen_addresses='*' -c unix_socket_directories=/tmp

# The Mirror Touch demo server with docker compose (docs/deploy.md).
#
#   export MTNET_TOKEN=$(python3 -c 'import secrets; print(secrets.token_urlsafe(24))')
#   docker compose -f docker/compose.yaml up -d --build
#
# Published on 127.0.0.1 only by default: put a reverse proxy with TLS in front
# (docs/deploy.md), or set MTNET_BIND=0.0.0.0 to publish on every interface.
services:
  mtnet:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: mirror-touch:latest
    environment:
      # The token every route wants (Authorization: Bearer T, or ?token=T), passed on
      # from the shell. Unset, the demo makes one, keeps it in the volume and
      # prints the share URL that carries it (docker compose logs mtnet).
      - MTNET_TOKEN
      # The address others reach the demo at (the proxy's https://YOUR-HOST, or
      # http://YOUR-HOST:PORT): the printed share URL uses it instead of the
      # container's own address, which other machines cannot reach.
      - MTNET_PUBLIC_URL
    ports:
      - "${MTNET_BIND:-127.0.0.1}:${MTNET_HOST_PORT:-8000}:8000"
    volumes:
      - mtnet-data:/data
    restart: unless-stopped
    # SIGTERM puts a running video job back in the queue; give it time to reach its next step.
    stop_grace_period: 30s

volumes:
  mtnet-data:

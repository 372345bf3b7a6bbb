# A Ray head, a Ray worker and the API, on one Docker host.
#
#   GRASPBANDIT_API_KEYS=change-me-please docker compose -f deploy/compose.yaml up --build
#
# The API container joins the cluster as a Ray node with no CPUs of its own
# (`ray start --address=ray-head:6379 --num-cpus=0`) and then connects with
# GRASPBANDIT_RAY_ADDRESS=auto, so it talks to Ray as a cluster node does
# rather than through the slow Ray Client.
x-image: &image
  image: graspbandit:0.1.0
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  shm_size: "1gb"
  environment: &ray-env
    OPENBLAS_NUM_THREADS: "1"
    RAY_USAGE_STATS_ENABLED: "0"

services:
  ray-head:
    <<: *image
    entrypoint: ["ray"]
    command: ["start", "--head", "--port=6379", "--num-cpus=2",
              "--include-dashboard=false", "--disable-usage-stats", "--block"]
    healthcheck:
      test: ["CMD", "ray", "status", "--address=127.0.0.1:6379"]
      interval: 10s
      timeout: 5s
      retries: 12

  ray-worker:
    <<: *image
    entrypoint: ["ray"]
    command: ["start", "--address=ray-head:6379", "--num-cpus=2", "--block"]
    depends_on:
      ray-head:
        condition: service_healthy
    deploy:
      replicas: 1

  api:
    <<: *image
    entrypoint: ["sh", "-c"]
    command:
      - "ray start --address=ray-head:6379 --num-cpus=0 && exec graspbandit serve --host 0.0.0.0 --port 8000"
    environment:
      <<: *ray-env
      GRASPBANDIT_SAMPLER: "ray"
      GRASPBANDIT_RAY_ADDRESS: "auto"
      GRASPBANDIT_DB: "/var/lib/graspbandit/graspbandit.db"
      GRASPBANDIT_API_KEYS: "${GRASPBANDIT_API_KEYS:?set GRASPBANDIT_API_KEYS}"
    ports:
      - "8000:8000"
    volumes:
      - graspbandit-data:/var/lib/graspbandit
    depends_on:
      ray-head:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2)"]
      interval: 15s
      timeout: 5s
      retries: 8

volumes:
  graspbandit-data:

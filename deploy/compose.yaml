# PostgreSQL, a Ray head, a Ray worker and two API replicas, on one Docker host.
#
#   GRASPBANDIT_API_KEYS=change-me-please POSTGRES_PASSWORD=change-me \
#     docker compose -f deploy/compose.yaml up --build
#
# The replicas (api on :8000, api-2 on :8001) share the PostgreSQL store: any
# replica answers for any job, and when one dies the other takes its running
# jobs over from their last checkpoint (docs/reliability.md). Put a load
# balancer in front of both ports, as the drills do.
#
# Each API container joins the cluster as a Ray node with no CPUs of its own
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

  postgres:
    image: postgres:15
    shm_size: "256mb"
    environment:
      POSTGRES_USER: graspbandit
      POSTGRES_DB: graspbandit
      POSTGRES_PASSWORD: "${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}"
    volumes:
      - graspbandit-db:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "graspbandit", "-d", "graspbandit"]
      interval: 5s
      timeout: 3s
      retries: 12

  api: &api
    <<: *image
    entrypoint: ["sh", "-c"]
    command:
      - "ray start --address=ray-head:6379 --num-cpus=0 && exec graspbandit serve --host 0.0.0.0 --port 8000"
    environment: &api-env
      <<: *ray-env
      GRASPBANDIT_SAMPLER: "ray"
      GRASPBANDIT_RAY_ADDRESS: "auto"
      GRASPBANDIT_DB: "postgresql://graspbandit:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@postgres:5432/graspbandit"
      GRASPBANDIT_REPLICA_ID: "api-1"
      GRASPBANDIT_DRAIN_S: "2"
      # Each replica starts its own sampler actors, 1 CPU each, on the shared Ray:
      # 2 replicas x 2 actors = the 4 CPUs of ray-head and ray-worker (by default a
      # replica would ask for all 4, and the second replica's pool would never start).
      GRASPBANDIT_RAY_NUM_ACTORS: "2"
      GRASPBANDIT_MAX_RUNNING_JOBS: "4"
      # Queued + running jobs of both replicas together, counted in PostgreSQL: 8
      # running slots and as many queued; beyond it every replica answers 503.
      GRASPBANDIT_MAX_CLUSTER_JOBS: "16"
      GRASPBANDIT_API_KEYS: "${GRASPBANDIT_API_KEYS:?set GRASPBANDIT_API_KEYS}"
    ports:
      - "8000:8000"
    stop_grace_period: 20s
    depends_on:
      ray-head:
        condition: service_healthy
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2)"]
      interval: 15s
      timeout: 5s
      retries: 8

  api-2:
    <<: *api
    environment:
      <<: *api-env
      GRASPBANDIT_REPLICA_ID: "api-2"
    ports:
      - "8001:8000"

volumes:
  graspbandit-db:

# graspbandit: one image for the API and the Ray nodes.
#
#   docker build -f deploy/Dockerfile -t graspbandit:0.1.0 .
#   docker run --rm -p 8000:8000 --shm-size=1g \
#       -e GRASPBANDIT_API_KEYS=change-me-please graspbandit:0.1.0
#
# Ray keeps its object store in /dev/shm: give the container at least the
# object store's size (GRASPBANDIT_RAY_OBJECT_STORE_MB, default 256 MiB)
# plus headroom, e.g. --shm-size=1g (compose: shm_size, Kubernetes: an
# emptyDir with medium: Memory mounted at /dev/shm).
FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README.md ./
COPY workers ./workers
COPY service ./service
COPY client ./client
# Versions are pinned in pyproject.toml (numpy, scipy, ray, fastapi, pydantic, ...).
RUN python -m venv /opt/graspbandit \
 && /opt/graspbandit/bin/pip install ".[server]"

FROM python:3.11-slim
LABEL org.opencontainers.image.title="graspbandit" \
      org.opencontainers.image.description="Grasp evaluation under shape uncertainty (GPIS + best-arm bandits on Ray)"
ENV PATH=/opt/graspbandit/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    OPENBLAS_NUM_THREADS=1 \
    GRASPBANDIT_DB=/var/lib/graspbandit/graspbandit.db
COPY --from=build /opt/graspbandit /opt/graspbandit
RUN useradd --create-home --uid 10001 graspbandit \
 && mkdir -p /var/lib/graspbandit \
 && chown graspbandit:graspbandit /var/lib/graspbandit
USER graspbandit
WORKDIR /home/graspbandit
VOLUME ["/var/lib/graspbandit"]
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=3s --start-period=30s --retries=3 \
  CMD ["python", "-c", "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2).status == 200 else 1)"]
ENTRYPOINT ["graspbandit"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8000"]

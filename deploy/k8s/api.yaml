# The graspbandit API beside the RayCluster: two stateless replicas (a
# Deployment with RollingUpdate and a PodDisruptionBudget), their Service and
# the Secrets with the API keys and the PostgreSQL URL. The replicas share the
# PostgreSQL store (postgres.yaml, or a managed database): a running job is
# leased to one replica, and another takes it over from its last checkpoint
# within GRASPBANDIT_LEASE_S + 1 s if that replica dies (docs/reliability.md).
# On SIGTERM a replica answers /readyz 503 "draining" for GRASPBANDIT_DRAIN_S
# (the Service stops routing to it), checkpoints its jobs, hands their leases
# back and exits.
#
# Each API pod joins the cluster as a Ray node with no CPUs
# (`ray start --address=graspbandit-head-svc:6379 --num-cpus=0`) and connects
# with GRASPBANDIT_RAY_ADDRESS=auto, not through the Ray Client.
apiVersion: v1
kind: Secret
metadata:
  name: graspbandit-api-keys
  labels:
    app.kubernetes.io/name: graspbandit
type: Opaque
stringData:
  # Replace before applying; comma-separated. Prefer GRASPBANDIT_API_KEY_HASHES
  # (hex SHA-256 of each key) so raw keys never sit in the cluster.
  api-keys: "change-me-please-0123456789"
---
apiVersion: v1
kind: Secret
metadata:
  name: graspbandit-db
  labels:
    app.kubernetes.io/name: graspbandit
type: Opaque
stringData:
  # Replace before applying: the database of postgres.yaml, or a managed one.
  url: "postgresql://graspbandit:change-me@graspbandit-postgres:5432/graspbandit"
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: graspbandit-api
  labels:
    app.kubernetes.io/name: graspbandit
    app.kubernetes.io/component: api
spec:
  replicas: 2
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0  # a new replica is ready before an old one drains
      maxSurge: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: graspbandit
      app.kubernetes.io/component: api
  template:
    metadata:
      labels:
        app.kubernetes.io/name: graspbandit
        app.kubernetes.io/component: api
    spec:
      terminationGracePeriodSeconds: 30  # drain 5 s + graceful shutdown + checkpoints
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
      containers:
        - name: api
          image: graspbandit:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["sh", "-c"]
          args:
            - "ray start --address=graspbandit-head-svc:6379 --num-cpus=0 && exec graspbandit serve --host 0.0.0.0 --port 8000"
          env:
            - name: GRASPBANDIT_SAMPLER
              value: "ray"
            - name: GRASPBANDIT_RAY_ADDRESS
              value: "auto"
            - name: GRASPBANDIT_DB
              valueFrom:
                secretKeyRef:
                  name: graspbandit-db
                  key: url
            - name: GRASPBANDIT_REPLICA_ID
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
            - name: GRASPBANDIT_LEASE_S
              value: "5"
            - name: GRASPBANDIT_DRAIN_S
              value: "5"
            # Each replica starts its own sampler actors (1 CPU each) on the RayCluster's
            # 9 CPUs (head 1 + 2 workers x 4): 3 per replica, so that during a rolling
            # update the surge replica's pool fits beside the two others (by default a
            # replica asks for every CPU and a second one never becomes ready).
            - name: GRASPBANDIT_RAY_NUM_ACTORS
              value: "3"
            - name: GRASPBANDIT_MAX_RUNNING_JOBS
              value: "6"
            # Queued + running jobs of all replicas together, counted in PostgreSQL:
            # 2 replicas x 6 running slots and as many queued; beyond it every replica
            # answers 503 saturated, however many replicas run.
            - name: GRASPBANDIT_MAX_CLUSTER_JOBS
              value: "24"
            - name: OPENBLAS_NUM_THREADS
              value: "1"
            - name: GRASPBANDIT_API_KEYS
              valueFrom:
                secretKeyRef:
                  name: graspbandit-api-keys
                  key: api-keys
          ports:
            - name: http
              containerPort: 8000
          resources:
            requests: {cpu: 500m, memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            initialDelaySeconds: 10
            periodSeconds: 15
            timeoutSeconds: 3
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            initialDelaySeconds: 5
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 1  # "draining" takes the replica out at once
          volumeMounts:
            - name: shm
              mountPath: /dev/shm
      volumes:
        - name: shm
          emptyDir:
            medium: Memory
            sizeLimit: 512Mi
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: graspbandit-api
  labels:
    app.kubernetes.io/name: graspbandit
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: graspbandit
      app.kubernetes.io/component: api
---
apiVersion: v1
kind: Service
metadata:
  name: graspbandit-api
  labels:
    app.kubernetes.io/name: graspbandit
spec:
  selector:
    app.kubernetes.io/name: graspbandit
    app.kubernetes.io/component: api
  ports:
    - name: http
      port: 80
      targetPort: http

# The graspbandit API beside the RayCluster: a Deployment, its Service and the
# Secret with the API keys. Each API pod joins the cluster as a Ray node with
# no CPUs (`ray start --address=graspbandit-head-svc:6379 --num-cpus=0`) and
# connects with GRASPBANDIT_RAY_ADDRESS=auto, not through the Ray Client.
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
apiVersion: apps/v1
kind: Deployment
metadata:
  name: graspbandit-api
  labels:
    app.kubernetes.io/name: graspbandit
    app.kubernetes.io/component: api
spec:
  replicas: 1
  strategy:
    type: Recreate  # one writer of the SQLite store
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
              value: "/var/lib/graspbandit/graspbandit.db"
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
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 6
          volumeMounts:
            - name: data
              mountPath: /var/lib/graspbandit
            - name: shm
              mountPath: /dev/shm
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: graspbandit-data
        - name: shm
          emptyDir:
            medium: Memory
            sizeLimit: 512Mi
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: graspbandit-data
  labels:
    app.kubernetes.io/name: graspbandit
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 5Gi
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

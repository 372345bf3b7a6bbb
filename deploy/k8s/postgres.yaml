# A single PostgreSQL 15 for trying the replicas out (prefer a managed database
# in production: backups, failover). Its password must match the URL in the
# graspbandit-db Secret of api.yaml.
apiVersion: v1
kind: Secret
metadata:
  name: graspbandit-postgres
  labels:
    app.kubernetes.io/name: graspbandit
type: Opaque
stringData:
  password: "change-me"
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: graspbandit-postgres
  labels:
    app.kubernetes.io/name: graspbandit
    app.kubernetes.io/component: postgres
spec:
  serviceName: graspbandit-postgres
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: graspbandit
      app.kubernetes.io/component: postgres
  template:
    metadata:
      labels:
        app.kubernetes.io/name: graspbandit
        app.kubernetes.io/component: postgres
    spec:
      containers:
        - name: postgres
          image: postgres:15
          env:
            - name: POSTGRES_USER
              value: graspbandit
            - name: POSTGRES_DB
              value: graspbandit
            - name: PGDATA
              value: /var/lib/postgresql/data/pgdata
            - name: POSTGRES_PASSWORD
              valueFrom:
                secretKeyRef:
                  name: graspbandit-postgres
                  key: password
          ports:
            - name: postgres
              containerPort: 5432
          readinessProbe:
            exec:
              command: ["pg_isready", "-U", "graspbandit", "-d", "graspbandit"]
            periodSeconds: 5
          resources:
            requests: {cpu: 250m, memory: 512Mi}
            limits: {cpu: "1", memory: 1Gi}
          volumeMounts:
            - name: data
              mountPath: /var/lib/postgresql/data
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 5Gi
---
apiVersion: v1
kind: Service
metadata:
  name: graspbandit-postgres
  labels:
    app.kubernetes.io/name: graspbandit
spec:
  selector:
    app.kubernetes.io/name: graspbandit
    app.kubernetes.io/component: postgres
  ports:
    - name: postgres
      port: 5432
      targetPort: postgres

# KubeRay RayCluster for graspbandit's sampler pool (needs the KubeRay operator).
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: graspbandit
  labels:
    app.kubernetes.io/name: graspbandit
    app.kubernetes.io/component: ray
spec:
  rayVersion: "2.60.0"
  headGroupSpec:
    rayStartParams:
      dashboard-host: "127.0.0.1"
      num-cpus: "1"
      object-store-memory: "268435456"
    template:
      metadata:
        labels:
          app.kubernetes.io/name: graspbandit
          app.kubernetes.io/component: ray-head
      spec:
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
        containers:
          - name: ray-head
            image: graspbandit:0.1.0
            imagePullPolicy: IfNotPresent
            env:
              - name: OPENBLAS_NUM_THREADS
                value: "1"
            ports:
              - containerPort: 6379
                name: gcs
            resources:
              requests: {cpu: "1", memory: 2Gi}
              limits: {cpu: "2", memory: 4Gi}
            volumeMounts:
              - name: shm
                mountPath: /dev/shm
        volumes:
          - name: shm
            emptyDir:
              medium: Memory
              sizeLimit: 1Gi
  workerGroupSpecs:
    - groupName: samplers
      replicas: 2
      minReplicas: 1
      maxReplicas: 8
      rayStartParams:
        object-store-memory: "268435456"
      template:
        metadata:
          labels:
            app.kubernetes.io/name: graspbandit
            app.kubernetes.io/component: ray-worker
        spec:
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
          containers:
            - name: ray-worker
              image: graspbandit:0.1.0
              imagePullPolicy: IfNotPresent
              env:
                - name: OPENBLAS_NUM_THREADS
                  value: "1"
              resources:
                requests: {cpu: "4", memory: 4Gi}
                limits: {cpu: "4", memory: 8Gi}
              volumeMounts:
                - name: shm
                  mountPath: /dev/shm
          volumes:
            - name: shm
              emptyDir:
                medium: Memory
                sizeLimit: 1Gi

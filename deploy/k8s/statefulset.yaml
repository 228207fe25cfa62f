# uav-env servers. A StatefulSet for its stable per-pod DNS names (uav-env-0.uav-env, ...):
# a session lives in one pod's memory, so clients address pods, not a balanced VIP. Pods start
# and stop in parallel: they share nothing.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: uav-env
  labels:
    app.kubernetes.io/name: uav-env
    app.kubernetes.io/component: server
spec:
  serviceName: uav-env
  replicas: 4
  podManagementPolicy: Parallel
  selector:
    matchLabels:
      app.kubernetes.io/name: uav-env
      app.kubernetes.io/component: server
  template:
    metadata:
      labels:
        app.kubernetes.io/name: uav-env
        app.kubernetes.io/component: server
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9090"
        prometheus.io/path: /metrics
    spec:
      # SIGTERM drains in-flight steps; 30 s is far more than one step takes.
      terminationGracePeriodSeconds: 30
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: server
          image: uav-env-server:0.1.0
          imagePullPolicy: IfNotPresent
          # --threads matches the CPU limit: one stepping thread per core the pod may use.
          args:
            - --host
            - 0.0.0.0
            - --port
            - "50051"
            - --metrics-port
            - "9090"
            - --log-format
            - json
            - --threads
            - "2"
            - --max-sessions
            - "64"
            - --session-idle-timeout
            - "600"
            # With a Secret of tokens mounted at /var/run/uav-env (see the README):
            # - --auth-token-file
            # - /var/run/uav-env/tokens
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: metrics
              containerPort: 9090
              protocol: TCP
          # Kubernetes' own gRPC probes (grpc.health.v1.Health/Check, plaintext, no metadata:
          # health is never behind the bearer token).
          startupProbe:
            grpc:
              port: 50051
              service: uav_env.v1.UavEnv
            periodSeconds: 1
            failureThreshold: 30
          readinessProbe:
            grpc:
              port: 50051
              service: uav_env.v1.UavEnv
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 50051
              service: uav_env.v1.UavEnv
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]

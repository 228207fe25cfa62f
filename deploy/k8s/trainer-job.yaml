# One training run over every ready server pod (apply after the servers are up):
#   kubectl apply -f deploy/k8s/trainer-job.yaml && kubectl logs -f job/uav-env-train
# `dns:///uav-env:50051` resolves the headless Service to every ready pod's address at start;
# the arenas are split over them and each pod's share is one session pinned to that pod.
apiVersion: batch/v1
kind: Job
metadata:
  name: uav-env-train
  labels:
    app.kubernetes.io/name: uav-env
    app.kubernetes.io/component: trainer
spec:
  backoffLimit: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: uav-env
        app.kubernetes.io/component: trainer
    spec:
      restartPolicy: Never
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: trainer
          image: uav-env-trainer:0.1.0
          imagePullPolicy: IfNotPresent
          args:
            - --server
            - dns:///uav-env:50051
            - --arenas
            - "256"
            - --out
            - /runs/k8s
            - --no-progress
          # With --auth-token-file on the servers, give the trainer the same token:
          # env:
          #   - name: UAV_ENV_TOKEN_FILE
          #     value: /var/run/uav-env/tokens
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              cpu: "4"
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: runs
              mountPath: /runs
      volumes:
        - name: runs
          emptyDir: {}

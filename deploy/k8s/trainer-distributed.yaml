# A data-parallel training run over several trainer pods (DD-PPO on torch.distributed), each
# pod one torchrun node of one rank, all stepping arenas on the server StatefulSet:
#   kubectl apply -f deploy/k8s/trainer-distributed.yaml && kubectl logs -f uav-env-ddp-0-xxxxx
#
# An Indexed Job (no operator needed) gives its pods stable DNS names through the headless
# Service below (`uav-env-ddp-<index>.uav-env-ddp`); pod 0 hosts torchrun's c10d rendezvous on
# port 29400 and every pod joins it there. Each rank takes its share of the server pods
# (`dns:///uav-env:50051` resolves to every ready one; ranks take every 4th) and of the arenas.
# Scale by changing parallelism, completions and --nnodes together. A rank that fails makes
# torchrun restart the group in place (--max-restarts) from the last checkpoint, which rank 0
# writes to /runs: mount a PersistentVolumeClaim there instead of the emptyDir to keep the run
# across pod losses too (the Job recreates failed pods up to backoffLimit).
apiVersion: v1
kind: Service
metadata:
  name: uav-env-ddp
  labels:
    app.kubernetes.io/name: uav-env
    app.kubernetes.io/component: ddp-rendezvous
spec:
  clusterIP: None
  # The rendezvous host must be resolvable before its pod is ready (it never serves probes).
  publishNotReadyAddresses: true
  selector:
    app.kubernetes.io/name: uav-env
    app.kubernetes.io/component: ddp-trainer
  ports:
    - name: rendezvous
      port: 29400
      targetPort: 29400
---
apiVersion: batch/v1
kind: Job
metadata:
  name: uav-env-ddp
  labels:
    app.kubernetes.io/name: uav-env
    app.kubernetes.io/component: ddp-trainer
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimit: 4
  template:
    metadata:
      labels:
        app.kubernetes.io/name: uav-env
        app.kubernetes.io/component: ddp-trainer
    spec:
      subdomain: uav-env-ddp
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
          command: ["torchrun"]
          args:
            - --nnodes=4
            - --nproc-per-node=1
            - --rdzv-backend=c10d
            - --rdzv-endpoint=uav-env-ddp-0.uav-env-ddp:29400
            - --rdzv-id=uav-env-ddp
            - --max-restarts=3
            - -m
            - uav_env_train.cli
            - --framework
            - torchrl
            - --distributed
            - --server
            - dns:///uav-env:50051
            - --arenas
            - "256"
            - --checkpoint-every
            - "200000"
            - --out
            - /runs/ddp
            - --no-progress
          ports:
            - name: rendezvous
              containerPort: 29400
          env:
            # A fresh store for each restarted group: torchrun's shared one can hand a
            # restarted group the old group's addresses (pytorch/pytorch#135712).
            - name: TORCH_DISABLE_SHARE_RDZV_TCP_STORE
              value: "1"
            # With --auth-token-file on the servers, give the trainers the same token:
            # - name: UAV_ENV_TOKEN_FILE
            #   value: /var/run/uav-env/tokens
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              cpu: "2"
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

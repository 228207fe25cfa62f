# Headless Service: no virtual IP and no load balancing. DNS answers `uav-env` with the
# address of every ready pod, and `uav-env-N.uav-env` with pod N's, so a trainer opens one
# connection per server (`dns:///uav-env:50051`) and pins each session to its server.
apiVersion: v1
kind: Service
metadata:
  name: uav-env
  labels:
    app.kubernetes.io/name: uav-env
    app.kubernetes.io/component: server
spec:
  clusterIP: None
  # Only pods whose gRPC readiness probe passes are in DNS; a stopping pod turns NOT_SERVING
  # and leaves it before it exits.
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: uav-env
    app.kubernetes.io/component: server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
    - name: metrics
      port: 9090
      targetPort: metrics
      protocol: TCP

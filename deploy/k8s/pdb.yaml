# Voluntary disruptions (node drains, upgrades) take one server at a time: the sessions on it
# are lost (the trainer sees NOT_FOUND or UNAVAILABLE and must recreate them), the others go on.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: uav-env
  labels:
    app.kubernetes.io/name: uav-env
    app.kubernetes.io/component: server
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: uav-env
      app.kubernetes.io/component: server

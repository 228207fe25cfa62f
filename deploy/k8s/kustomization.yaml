# The servers: kubectl apply -k deploy/k8s   (the trainer Job is applied on its own)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - service.yaml
  - statefulset.yaml
  - pdb.yaml

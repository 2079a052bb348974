# vgiga server on Kubernetes: `kubectl apply -k deploy/k8s` (see docs/deployment.md).
# Set the image to the one you pushed:  kustomize edit set image vgiga-service=REGISTRY/vgiga-service:TAG
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - models-pvc.yaml
  - deployment.yaml
  - service.yaml
  - hpa.yaml
  - pdb.yaml

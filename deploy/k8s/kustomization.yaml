# vgiga server on Kubernetes: `kubectl apply -k deploy/k8s` (see docs/deployment.md).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - models-pvc.yaml
  - deployment.yaml
  - service.yaml
  - hpa.yaml
  - pdb.yaml
# Where your cluster pulls the service image from: set newName to the image you pushed
# (docker tag vgiga-service:0.1.0 REGISTRY/vgiga-service:0.1.0 && docker push ...).
images:
  - name: vgiga-service
    newName: vgiga-service
    newTag: 0.1.0

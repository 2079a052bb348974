# Envoy in the cluster, in front of the vgiga server pods: `kubectl apply -k deploy/envoy`
# (after `kubectl apply -k deploy/k8s`, in the same namespace). Clients that use the
# `vgiga-proxy` Service get every request balanced over all ready server pods, gRPC
# included; the `vgiga` Service alone balances gRPC per connection.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - proxy.yaml
configMapGenerator:
  - name: vgiga-proxy
    files:
      - envoy.yaml

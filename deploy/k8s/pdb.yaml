# Keep one replica serving through node drains and cluster upgrades.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: vgiga-server
  labels:
    app.kubernetes.io/name: vgiga
    app.kubernetes.io/component: server
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: vgiga
      app.kubernetes.io/component: server

# Inference is CPU-bound: scale on CPU use against the request (2 cores a pod). Scale
# down slowly, so that a burst of requests does not make replicas come and go.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: vgiga-server
  labels:
    app.kubernetes.io/name: vgiga
    app.kubernetes.io/component: server
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: vgiga-server
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60

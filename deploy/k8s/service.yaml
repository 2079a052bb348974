# vgiga: one ClusterIP Service with both ports, for in-cluster REST clients and for a
# gateway or service mesh that balances gRPC per request (appProtocol tells it HTTP/2).
# vgiga-pods: headless, so that DNS gives every ready pod: what the in-cluster Envoy
# (deploy/envoy, `kubectl apply -k deploy/envoy`) balances over per request, and what
# gRPC clients that balance themselves use:
#   grpc.insecure_channel("dns:///vgiga-pods:50051",
#                         options=[("grpc.lb_policy_name", "round_robin")])
apiVersion: v1
kind: Service
metadata:
  name: vgiga
  labels:
    app.kubernetes.io/name: vgiga
    app.kubernetes.io/component: server
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: vgiga
    app.kubernetes.io/component: server
  ports:
    - name: http
      port: 8000
      targetPort: http
      protocol: TCP
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: kubernetes.io/h2c
---
apiVersion: v1
kind: Service
metadata:
  name: vgiga-pods
  labels:
    app.kubernetes.io/name: vgiga
    app.kubernetes.io/component: server
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: vgiga
    app.kubernetes.io/component: server
  ports:
    - name: http
      port: 8000
      targetPort: http
      protocol: TCP
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: kubernetes.io/h2c

# Server settings, as VGIGA_* environment variables (vgiga_service.settings). The control
# token is not here: it comes from the Secret `vgiga-control` (docs/deployment.md).
apiVersion: v1
kind: ConfigMap
metadata:
  name: vgiga-server
  labels:
    app.kubernetes.io/name: vgiga
    app.kubernetes.io/component: server
data:
  VGIGA_MODELS: /models
  VGIGA_HTTP_PORT: "8000"
  VGIGA_GRPC_PORT: "50051"
  # A Service balances per connection: a gRPC client would stay on one pod forever.
  # Closing connections at this age makes clients reconnect and spread over new pods.
  VGIGA_GRPC_MAX_CONNECTION_AGE_S: "60"
  # Below terminationGracePeriodSeconds minus the preStop sleep, so draining finishes.
  VGIGA_DRAIN_TIMEOUT_S: "30"
  # Grasp samples one request may decode (band centres x num_samples), ~300 MiB per 10^6:
  # with up to VGIGA_MAX_BATCH (3) requests computed at once, ~1 GiB above the model's
  # ~400 MiB at most, inside the pod's 4Gi limit (docs/api.md).
  VGIGA_MAX_SAMPLES: "1048576"
  # One torch thread pool per pod sized to its CPU request (deployment.yaml).
  VGIGA_TORCH_THREADS: "2"
  VGIGA_LOG_LEVEL: info

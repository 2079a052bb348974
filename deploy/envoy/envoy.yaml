# Envoy in front of the vgiga server replicas: the docker-compose `proxy` service, and
# in Kubernetes `kubectl apply -k deploy/envoy` (kustomization.yaml beside this file).
#
# Why a proxy: compose DNS and a Kubernetes Service balance per *connection*; a gRPC
# client keeps one HTTP/2 connection, so without this every request of a client would
# land on the one replica it first connected to. Envoy terminates the client's
# connection and picks an upstream replica per *request* (round robin) over its own
# HTTP/2 connections to every replica.
#
# Replicas: `vgiga-pods` resolves to one address per replica: in compose it is the
# server service's network alias (`docker compose up --scale server=N`), in Kubernetes
# the headless Service (deploy/k8s/service.yaml, every ready pod). The DNS clusters
# (STRICT_DNS in older Envoy configs: one upstream host per address) re-resolve it every
# 5 s, so replicas added or removed join or leave the rotation. Active health checks route only to
# replicas whose model is loaded (REST /readyz, the gRPC health service).
#
# Detection is idempotent (same request, same seed, same answer), so requests that did
# not reach a replica or were refused by a draining one are retried on another replica
# (a gRPC server that is shutting down cancels calls that arrive after it stopped taking
# work: CANCELLED is retried too).
# Admin (stats, /clusters) on the loopback only: it can also stop Envoy.
admin:
  address:
    socket_address: {address: 127.0.0.1, port_value: 9901}

static_resources:
  listeners:
    - name: rest
      address:
        socket_address: {address: 0.0.0.0, port_value: 8000}
      # A retry replays the request, so Envoy keeps its body, up to this limit; above the
      # server's own cap (VGIGA_MAX_BODY_BYTES, 2 MiB by default) so every request can be.
      per_connection_buffer_limit_bytes: 4194304
      filter_chains:
        - filters:
            - name: envoy.filters.network.http_connection_manager
              typed_config:
                "@type": type.googleapis.com/envoy.extensions.filters.network.http_connection_manager.v3.HttpConnectionManager
                stat_prefix: rest
                codec_type: AUTO
                route_config:
                  name: rest
                  virtual_hosts:
                    - name: vgiga_rest
                      domains: ["*"]
                      routes:
                        - match: {prefix: "/"}
                          route:
                            cluster: vgiga_rest
                            timeout: 120s
                            retry_policy:
                              retry_on: connect-failure,refused-stream,reset,retriable-status-codes
                              retriable_status_codes: [503]
                              num_retries: 2
                              retry_host_predicate:
                                - name: envoy.retry_host_predicates.previous_hosts
                                  typed_config:
                                    "@type": type.googleapis.com/envoy.extensions.retry.host.previous_hosts.v3.PreviousHostsPredicate
                              host_selection_retry_max_attempts: 5
                http_filters:
                  - name: envoy.filters.http.router
                    typed_config:
                      "@type": type.googleapis.com/envoy.extensions.filters.http.router.v3.Router
    - name: grpc
      address:
        socket_address: {address: 0.0.0.0, port_value: 50051}
      # A retry replays the request, so Envoy keeps its body, up to this limit; above the
      # server's own cap (VGIGA_MAX_BODY_BYTES, 2 MiB by default) so every request can be.
      per_connection_buffer_limit_bytes: 4194304
      filter_chains:
        - filters:
            - name: envoy.filters.network.http_connection_manager
              typed_config:
                "@type": type.googleapis.com/envoy.extensions.filters.network.http_connection_manager.v3.HttpConnectionManager
                stat_prefix: grpc
                codec_type: HTTP2
                route_config:
                  name: grpc
                  virtual_hosts:
                    - name: vgiga_grpc
                      domains: ["*"]
                      routes:
                        - match: {prefix: "/"}
                          route:
                            cluster: vgiga_grpc
                            timeout: 120s
                            retry_policy:
                              retry_on: connect-failure,refused-stream,reset,unavailable,cancelled
                              num_retries: 2
                              retry_host_predicate:
                                - name: envoy.retry_host_predicates.previous_hosts
                                  typed_config:
                                    "@type": type.googleapis.com/envoy.extensions.retry.host.previous_hosts.v3.PreviousHostsPredicate
                              host_selection_retry_max_attempts: 5
                http_filters:
                  - name: envoy.filters.http.router
                    typed_config:
                      "@type": type.googleapis.com/envoy.extensions.filters.http.router.v3.Router

  clusters:
    - name: vgiga_rest
      cluster_type:
        name: envoy.clusters.dns
        typed_config:
          "@type": type.googleapis.com/envoy.extensions.clusters.dns.v3.DnsCluster
          dns_lookup_family: V4_ONLY
          dns_refresh_rate: 5s
      lb_policy: ROUND_ROBIN
      connect_timeout: 2s
      load_assignment:
        cluster_name: vgiga_rest
        endpoints:
          - lb_endpoints:
              - endpoint:
                  address:
                    socket_address: {address: vgiga-pods, port_value: 8000}
      health_checks:
        - timeout: 2s
          interval: 3s
          unhealthy_threshold: 2
          healthy_threshold: 1
          http_health_check: {path: /readyz}
    - name: vgiga_grpc
      cluster_type:
        name: envoy.clusters.dns
        typed_config:
          "@type": type.googleapis.com/envoy.extensions.clusters.dns.v3.DnsCluster
          dns_lookup_family: V4_ONLY
          dns_refresh_rate: 5s
      lb_policy: ROUND_ROBIN
      connect_timeout: 2s
      typed_extension_protocol_options:
        envoy.extensions.upstreams.http.v3.HttpProtocolOptions:
          "@type": type.googleapis.com/envoy.extensions.upstreams.http.v3.HttpProtocolOptions
          explicit_http_config:
            http2_protocol_options: {}
      load_assignment:
        cluster_name: vgiga_grpc
        endpoints:
          - lb_endpoints:
              - endpoint:
                  address:
                    socket_address: {address: vgiga-pods, port_value: 50051}
      health_checks:
        - timeout: 2s
          interval: 3s
          unhealthy_threshold: 2
          healthy_threshold: 1
          grpc_health_check: {}

# The in-cluster proxy: envoy.yaml (beside this file, as the ConfigMap `vgiga-proxy`)
# balances over the headless Service `vgiga-pods` of deploy/k8s.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: vgiga-proxy
  labels:
    app.kubernetes.io/name: vgiga
    app.kubernetes.io/component: proxy
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: vgiga
      app.kubernetes.io/component: proxy
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: vgiga
        app.kubernetes.io/component: proxy
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 101  # the image's envoy user
        runAsGroup: 101
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: envoy
          image: envoyproxy/envoy:v1.40.0
          command: ["envoy"]
          # Worker threads: the default is one per core of the node, not of the request.
          # No hot restart: Kubernetes replaces pods (and no shared memory is needed).
          args: ["-c", "/etc/envoy/envoy.yaml", "--concurrency", "2", "--disable-hot-restart",
                 "--log-level", "warn"]
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
            - name: grpc
              containerPort: 50051
              protocol: TCP
          readinessProbe:
            tcpSocket: {port: http}
            periodSeconds: 5
          livenessProbe:
            tcpSocket: {port: http}
            periodSeconds: 10
            failureThreshold: 3
          lifecycle:
            preStop:
              sleep:
                seconds: 5
          resources:
            requests:
              cpu: 250m
              memory: 128Mi
            limits:
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: config
              mountPath: /etc/envoy
              readOnly: true
      volumes:
        - name: config
          configMap:
            name: vgiga-proxy
---
apiVersion: v1
kind: Service
metadata:
  name: vgiga-proxy
  labels:
    app.kubernetes.io/name: vgiga
    app.kubernetes.io/component: proxy
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: vgiga
    app.kubernetes.io/component: proxy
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

# Stateless vgiga server replicas. Probes: startup and readiness on /readyz (a checkpoint
# is loaded and warmed), liveness on /healthz (the process answers). Termination: the pod
# leaves the Service endpoints, the preStop sleep lets that reach every proxy, then
# SIGTERM makes the server refuse new work and finish what is in flight.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: vgiga-server
  labels:
    app.kubernetes.io/name: vgiga
    app.kubernetes.io/component: server
spec:
  replicas: 2
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: vgiga
      app.kubernetes.io/component: server
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: vgiga
        app.kubernetes.io/component: server
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: vgiga
              app.kubernetes.io/component: server
      containers:
        - name: server
          image: vgiga-service:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["vgiga", "serve"]
          envFrom:
            - configMapRef:
                name: vgiga-server
          env:
            - name: VGIGA_CONTROL_TOKEN
              valueFrom:
                secretKeyRef:
                  name: vgiga-control
                  key: token
                  optional: true
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
            - name: grpc
              containerPort: 50051
              protocol: TCP
          startupProbe:
            # Covers the checkpoint load and warm-up: up to 60 x 5 s before liveness starts.
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 60
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            preStop:
              sleep:
                seconds: 5
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: models
              mountPath: /models
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: models
          persistentVolumeClaim:
            claimName: vgiga-models
            readOnly: true
        - name: tmp
          emptyDir: {}

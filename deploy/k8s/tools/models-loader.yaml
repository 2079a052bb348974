# A pod that mounts the model volume writable, to fill it and to drop in new versions
# (the server pods mount it read-only). Not part of `kubectl apply -k deploy/k8s`:
#   kubectl apply -f deploy/k8s/tools/models-loader.yaml
#   kubectl cp /path/to/export/vgiga/4 vgiga-models-loader:/models/vgiga/.4.tmp
#   kubectl exec vgiga-models-loader -- mv /models/vgiga/.4.tmp /models/vgiga/4
#   kubectl delete pod vgiga-models-loader
# It runs the service image (it has tar for `kubectl cp`) as the servers' user, so what it
# writes is theirs to read.
apiVersion: v1
kind: Pod
metadata:
  name: vgiga-models-loader
  labels:
    app.kubernetes.io/name: vgiga
    app.kubernetes.io/component: models-loader
spec:
  restartPolicy: Never
  terminationGracePeriodSeconds: 1
  securityContext:
    runAsNonRoot: true
    runAsUser: 10001
    runAsGroup: 10001
    fsGroup: 10001
    seccompProfile:
      type: RuntimeDefault
  containers:
    - name: loader
      image: vgiga-service:0.1.0
      command: ["sleep", "infinity"]
      securityContext:
        allowPrivilegeEscalation: false
        capabilities:
          drop: ["ALL"]
      resources:
        requests:
          cpu: 100m
          memory: 64Mi
      volumeMounts:
        - name: models
          mountPath: /models
  volumes:
    - name: models
      persistentVolumeClaim:
        claimName: vgiga-models

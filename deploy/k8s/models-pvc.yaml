# The model repository (models/<name>/<version>/), shared by every replica and mounted
# read-only at /models. ReadWriteMany so that replicas on different nodes can mount it
# and a new version can be copied in while they run: use a storage class that supports it
# (NFS, CephFS, EFS, Filestore, Azure Files); set storageClassName for your cluster.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: vgiga-models
  labels:
    app.kubernetes.io/name: vgiga
    app.kubernetes.io/component: models
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 2Gi

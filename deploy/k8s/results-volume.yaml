# The shared folder every shard writes into and the merge reads: a volume many pods mount at once
# (ReadWriteMany: NFS, CephFS, a cloud file store). Size it for trials.jsonl (~1 kB per trial) and
# the figures.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: fame-results
  labels:
    app.kubernetes.io/name: fame
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 1Gi

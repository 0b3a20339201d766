# A `fame eval` sweep as an Indexed Job: completion index K runs the K-th of N shards
# (`--shard K/N`, N = completions) into /results/<sweep>/shard-K. Pods are independent and
# resumable: a pod that is retried goes on from its shard's trials.jsonl.
#
#   kubectl apply -f deploy/k8s/results-volume.yaml
#   kubectl apply -f deploy/k8s/eval-indexed-job.yaml
#   kubectl wait --for=condition=complete --timeout=24h job/fame-eval
#   kubectl apply -f deploy/k8s/merge-job.yaml
#
# Change the protocol in `args`, N in both `completions` and FAME_SHARDS, the parallelism to the
# pods the cluster may run at once, the image to where `deploy/Dockerfile` was pushed.
apiVersion: batch/v1
kind: Job
metadata:
  name: fame-eval
  labels:
    app.kubernetes.io/name: fame
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 2
  maxFailedIndexes: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: fame
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: fame:latest
          imagePullPolicy: IfNotPresent
          env:
            - name: FAME_SHARDS
              value: "16"
            - name: FAME_SWEEP
              value: paper-protocol
          command: ["/bin/sh", "-c"]
          # JOB_COMPLETION_INDEX is set by the Job controller in every pod of an Indexed Job.
          args:
            - >-
              exec fame eval --controllers com_balance,force_balance,fame --trials 500 --jobs 2
              --shard "${JOB_COMPLETION_INDEX}/${FAME_SHARDS}"
              --out "/results/${FAME_SWEEP}/shard-${JOB_COMPLETION_INDEX}"
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 2Gi
          volumeMounts:
            - name: results
              mountPath: /results
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: fame-results

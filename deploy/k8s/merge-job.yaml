# After job/fame-eval completed: the shards merged into the reports one run would have written
# (/results/<sweep>/merged: results.md, results.csv, trials.jsonl, figures/). `fame report`
# refuses shards of different protocols and names missing or duplicated trials.
apiVersion: batch/v1
kind: Job
metadata:
  name: fame-merge
  labels:
    app.kubernetes.io/name: fame
spec:
  backoffLimit: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: fame
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: fame:latest
          imagePullPolicy: IfNotPresent
          env:
            - name: FAME_SHARDS
              value: "16"
            - name: FAME_SWEEP
              value: paper-protocol
          command: ["/bin/sh", "-c"]
          args:
            - >-
              k=0; set --; while [ "$k" -lt "$FAME_SHARDS" ]; do set -- "$@" "/results/$FAME_SWEEP/shard-$k"; k=$((k+1)); done;
              exec fame report --out "/results/$FAME_SWEEP/merged" "$@"
          resources:
            requests:
              cpu: "1"
              memory: 512Mi
          volumeMounts:
            - name: results
              mountPath: /results
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: fame-results

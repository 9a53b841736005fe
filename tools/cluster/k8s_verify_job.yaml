# After datagen-render has completed: checks every frame, prints the shards to re-run and the checksum.
# The Job fails (exit status 1) when the dataset is incomplete.
apiVersion: batch/v1
kind: Job
metadata:
  name: datagen-verify
spec:
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: verify
          image: registry.example.com/nocs-vit:latest
          workingDir: /app
          command: [.venv/bin/datagen, verify, --config, configs/bench.yaml, --out, /data/bench, --num-shards, "32"]
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: nocs-data}

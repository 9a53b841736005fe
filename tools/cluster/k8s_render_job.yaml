# Renders a config's dataset as a Kubernetes Indexed Job: pod k runs shard k of `completions`.
#
#   kubectl apply -f tools/cluster/k8s_render_job.yaml
#   kubectl wait --for=condition=complete --timeout=24h job/datagen-render
#   kubectl apply -f tools/cluster/k8s_verify_job.yaml && kubectl logs -f job/datagen-verify
#
# Edit: the image (this repository with `make setup` done, e.g. built from python:3.11 with
# `apt-get install libosmesa6`), the volume that holds the dataset, and keep --num-shards equal to
# completions (the pod's environment holds only its index, JOB_COMPLETION_INDEX). A failed pod is
# retried (backoffLimitPerIndex, Kubernetes >= 1.29); a re-run of the Job skips complete frames.
apiVersion: batch/v1
kind: Job
metadata:
  name: datagen-render
spec:
  completionMode: Indexed
  completions: 32
  parallelism: 16
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: render
          image: registry.example.com/nocs-vit:latest
          workingDir: /app
          command: [.venv/bin/datagen, render, --config, configs/bench.yaml, --out, /data/bench,
                    --shard, auto, --num-shards, "32", --workers, "4"]
          resources:
            requests: {cpu: "4", memory: 8Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: nocs-data}

# A KubeRay RayCluster for recipes/grpo_7b.yaml: one CPU head (schedules no
# actors: num-cpus 0) and one 8-GPU worker that holds the whole placement group
# (8 learner ranks + 8 vLLM engines, colocated at 0.5 GPU each), the reward
# workers and the job driver. tests/test_cluster.py checks it fits the recipe.
#   kubectl apply -f cluster/kuberay.yaml
#   kubectl port-forward svc/r2dist-head-svc 8265:8265
#   ray job submit --address http://127.0.0.1:8265 --runtime-env cluster/runtime_env.yaml \
#     -- python -m r2dist.launch recipe=grpo_7b output_dir=/data/outputs/grpo_7b
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: r2dist
spec:
  rayVersion: "2.61.0"  # = the ray pin in pyproject.toml
  headGroupSpec:
    rayStartParams:
      num-cpus: "0"  # the head only schedules
      dashboard-host: "0.0.0.0"
    template:
      spec:
        containers:
          - name: ray-head
            # rayproject/ray:2.61.0-py311-gpu plus docs/gpu.md's install and this checkout
            # (the job driver runs on the head and imports r2dist too).
            image: ghcr.io/your-org/r2dist-gpu:ray2.61.0
            ports:
              - {containerPort: 6379, name: gcs}
              - {containerPort: 8265, name: dashboard}
              - {containerPort: 10001, name: client}
            resources:
              requests: {cpu: "4", memory: 16Gi}
              limits: {cpu: "4", memory: 16Gi}
            env:
              - {name: RAY_AUTH_MODE, value: token}
            volumeMounts:
              - {name: data, mountPath: /data}
        volumes:
          - name: data
            persistentVolumeClaim: {claimName: r2dist-data}  # datasets, models, outputs (ReadWriteMany)
  workerGroupSpecs:
    - groupName: gpu8
      replicas: 1
      minReplicas: 1
      maxReplicas: 1
      rayStartParams:
        num-cpus: "64"
        num-gpus: "8"
      template:
        spec:
          containers:
            - name: ray-worker
              image: ghcr.io/your-org/r2dist-gpu:ray2.61.0
              resources:
                requests: {cpu: "64", memory: 900Gi, nvidia.com/gpu: "8"}
                limits: {cpu: "64", memory: 900Gi, nvidia.com/gpu: "8"}
              volumeMounts:
                - {name: data, mountPath: /data}
                - {name: dshm, mountPath: /dev/shm}  # NCCL and vLLM need a large /dev/shm
          volumes:
            - name: data
              persistentVolumeClaim: {claimName: r2dist-data}
            - name: dshm
              emptyDir: {medium: Memory, sizeLimit: 64Gi}
          tolerations:
            - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}

# A KubeRay RayCluster for recipes/grpo_7b.yaml: one CPU head that schedules no
# actors (num-cpus 0) and runs the job driver (Ray runs a submitted job's
# entrypoint on the head), and one 8-GPU worker that holds the whole placement
# group (8 learner ranks + 8 vLLM engines, colocated at 0.5 GPU each) and the
# reward workers. tests/test_cluster.py checks it fits the recipe.
#
# Both pods mount the PersistentVolumeClaim r2dist-data (ReadWriteMany, e.g. on
# NFS, EFS or Filestore: bring your own) at /data; datasets, the HF cache
# (runtime_env.yaml), model directories, checkpoints and outputs live there.
#
# Token auth: head and worker both run with RAY_AUTH_MODE=token and read the
# same token from the Secret r2dist-ray-token (KubeRay >= 1.5.1 can instead make
# one itself with spec.authOptions; this manifest works with any KubeRay):
#   ray get-auth-token --generate > /dev/null      # ~/.ray/auth_token on this machine
#   kubectl create secret generic r2dist-ray-token --from-file=auth_token=$HOME/.ray/auth_token
#   kubectl create secret generic r2dist-wandb --from-literal=api_key=...   # only for logging.wandb_mode=online
#   kubectl apply -f cluster/kuberay.yaml
#   kubectl port-forward svc/r2dist-head-svc 8265:8265 &
#   export RAY_AUTH_MODE=token                       # ray job submit sends ~/.ray/auth_token
#   ray job submit --address http://127.0.0.1:8265 --runtime-env cluster/runtime_env.yaml -- \
#     python -m r2dist.launch recipe=sft_7b output_dir=/data/outputs/sft_7b \
#     data.train_path=/data/nuscenes_r2_6k/train data.eval_path=/data/nuscenes/val
#   ray job submit --address http://127.0.0.1:8265 --runtime-env cluster/runtime_env.yaml -- \
#     python -m r2dist.launch recipe=grpo_7b output_dir=/data/outputs/grpo_7b \
#     model.name_or_path=/data/outputs/sft_7b/models/sft \
#     data.train_path=/data/nuscenes_r2_6k/train data.eval_path=/data/nuscenes/val
# From another machine: RAY_AUTH_TOKEN="$(kubectl get secret r2dist-ray-token
# -o jsonpath='{.data.auth_token}' | base64 -d)" instead of the token file.
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: r2dist
spec:
  rayVersion: "2.61.0"  # = the ray pin in pyproject.toml
  headGroupSpec:
    rayStartParams:
      num-cpus: "0"  # the head only schedules and runs the job driver
      dashboard-host: "0.0.0.0"  # for the Service; every request must carry the token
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
              - {name: RAY_AUTH_MODE, value: token}  # the same on the worker group
              - name: RAY_AUTH_TOKEN
                valueFrom: {secretKeyRef: {name: r2dist-ray-token, key: auth_token}}
              # The driver logs to wandb; only logging.wandb_mode=online needs the key.
              - name: WANDB_API_KEY
                valueFrom: {secretKeyRef: {name: r2dist-wandb, key: api_key, optional: true}}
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
              env:
                - {name: RAY_AUTH_MODE, value: token}  # the same as the head
                - name: RAY_AUTH_TOKEN
                  valueFrom: {secretKeyRef: {name: r2dist-ray-token, key: auth_token}}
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

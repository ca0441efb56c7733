# `ray up` for recipes/grpo_7b.yaml on AWS: a CPU head that schedules no actors
# (the job driver runs there) and one 8 x A100 80 GB worker (p4de.24xlarge) for
# the whole placement group and the reward workers.
# tests/test_cluster.py checks the declared resources fit the recipe.
#
# Before the first `ray up`, point initialization_commands at YOUR shared file
# system (an EFS id below): every node mounts it at /data, where datasets, the
# HF cache (runtime_env.yaml), model directories, checkpoints and outputs live.
#
# Token auth (Ray 2.61's default, `auth_mode: token` below): `ray up` ships this
# machine's ~/.ray/auth_token (made if missing; or $RAY_AUTH_TOKEN) to the head
# and the worker, and `ray job submit` sends the same token. The dashboard
# listens on the head's 127.0.0.1 only: reach it through `ray dashboard`'s SSH tunnel.
#   ray up cluster/ray_up.yaml
#   ray dashboard cluster/ray_up.yaml &        # forwards 8265 to localhost
#   export RAY_AUTH_MODE=token                 # if the local trial of docs/ray.md set it to disabled
#   ray job submit --address http://127.0.0.1:8265 --runtime-env cluster/runtime_env.yaml -- \
#     python -m r2dist.launch recipe=sft_7b output_dir=/data/outputs/sft_7b \
#     data.train_path=/data/nuscenes_r2_6k/train data.eval_path=/data/nuscenes/val
#   ray job submit --address http://127.0.0.1:8265 --runtime-env cluster/runtime_env.yaml -- \
#     python -m r2dist.launch recipe=grpo_7b output_dir=/data/outputs/grpo_7b \
#     model.name_or_path=/data/outputs/sft_7b/models/sft \
#     data.train_path=/data/nuscenes_r2_6k/train data.eval_path=/data/nuscenes/val
cluster_name: r2dist
auth_mode: token  # the same RAY_AUTH_MODE on the head and the worker, token shipped by `ray up`
max_workers: 1
upscaling_speed: 1.0
idle_timeout_minutes: 30
provider:
  type: aws
  region: us-east-1
  availability_zone: us-east-1a
  cache_stopped_nodes: false
auth:
  ssh_user: ubuntu
docker:
  image: rayproject/ray:2.61.0-py311-gpu  # = the ray pin in pyproject.toml
  container_name: ray
  # /data: the host's mount of the shared file system (initialization_commands), seen by the container.
  run_options: ["--shm-size=64g", "--ulimit memlock=-1", "-v /data:/data"]
available_node_types:
  head:
    resources: {CPU: 0}  # the head only schedules
    node_config:
      InstanceType: m6i.2xlarge
      BlockDeviceMappings:
        - {DeviceName: /dev/sda1, Ebs: {VolumeSize: 200}}
  gpu8:
    min_workers: 1
    max_workers: 1
    resources: {CPU: 96, GPU: 8}
    node_config:
      InstanceType: p4de.24xlarge
      BlockDeviceMappings:
        - {DeviceName: /dev/sda1, Ebs: {VolumeSize: 1000}}
head_node_type: head
# Run `ray up` from the repository root: this checkout goes to every node.
file_mounts:
  ~/r2dist: .
# Shared storage, on the host before the container starts: datasets, models and
# outputs must be on storage every node sees (learner rank 0 writes checkpoints
# and models, rollout workers read model directories, the driver on the head
# writes metrics and summary.json). EDIT: fs-XXXXXXXX is a placeholder for YOUR
# EFS file system (in this region, with a mount target in us-east-1a whose
# security group admits NFS, TCP 2049, from the nodes); any NFS export works
# the same way (replace the address).
initialization_commands:
  - command -v mount.nfs4 >/dev/null || (sudo apt-get update -y && sudo apt-get install -y nfs-common)
  - sudo mkdir -p /data
  - >-
    mountpoint -q /data || sudo mount -t nfs4
    -o nfsvers=4.1,rsize=1048576,wsize=1048576,hard,timeo=600,retrans=2,noresvport
    fs-XXXXXXXX.efs.us-east-1.amazonaws.com:/ /data
  - sudo chmod 1777 /data  # writable by the container's user (ray), like /tmp
# docs/gpu.md, "Install on a GPU node": vLLM first (it brings torch 2.14 + CUDA),
# then r2dist without its CPU torch pin, then r2dist's other dependencies.
setup_commands:
  - pip install vllm==0.34.0
  - pip install --no-deps -e ~/r2dist
  - >-
    pip install "transformers==5.22.2" "tokenizers>=0.23,<0.24" "accelerate==1.16.0"
    "deepspeed==0.20.2" "ray[default,tune]==2.61.0" "omegaconf==2.4.0" "wandb==0.31.0"
    "numpy>=2.0,<2.5" "pillow>=12" "shapely>=2.0,<3" "matplotlib>=3.8" "tqdm>=4.66"
    "safetensors>=0.4" "httpx>=0.27,<1"
head_start_ray_commands:
  - ray stop
  # 127.0.0.1: the dashboard (job submission) is reached through `ray dashboard`'s SSH tunnel only.
  - ray start --head --port=6379 --dashboard-host=127.0.0.1 --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ray stop
  - ray start --address=$RAY_HEAD_IP:6379

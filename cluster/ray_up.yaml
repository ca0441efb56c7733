# `ray up` for recipes/grpo_7b.yaml on AWS: a CPU head that schedules nothing
# and one 8 x A100 80 GB worker (p4de.24xlarge) for the whole placement group.
# tests/test_cluster.py checks the declared resources fit the recipe.
#   ray up cluster/ray_up.yaml
#   ray dashboard cluster/ray_up.yaml        # forwards 8265 to localhost
#   ray job submit --address http://127.0.0.1:8265 --runtime-env cluster/runtime_env.yaml \
#     -- python -m r2dist.launch recipe=grpo_7b output_dir=/shared/outputs/grpo_7b
cluster_name: r2dist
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
  run_options: ["--shm-size=64g", "--ulimit memlock=-1"]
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
# Datasets, models and outputs must be on storage every node sees (the learner
# writes checkpoints from its rank 0 node, rollout workers read model dirs).
initialization_commands: []
# docs/gpu.md, "Install on a GPU node": vLLM first (it brings torch 2.14 + CUDA),
# then r2dist without its CPU torch pin, then r2dist's other dependencies.
setup_commands:
  - pip install vllm==0.34.0
  - pip install --no-deps -e ~/r2dist
  - >-
    pip install "transformers==5.22.2" "tokenizers>=0.23,<0.24" "accelerate==1.16.0"
    "deepspeed==0.20.2" "ray[default]==2.61.0" "omegaconf==2.4.0" "wandb==0.31.0"
    "numpy>=2.0,<2.5" "pillow>=12" "shapely>=2.0,<3" "matplotlib>=3.8" "tqdm>=4.66"
    "safetensors>=0.4"
head_start_ray_commands:
  - ray stop
  - ray start --head --port=6379 --dashboard-host=0.0.0.0 --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ray stop
  - ray start --address=$RAY_HEAD_IP:6379

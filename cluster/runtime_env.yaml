# The runtime_env of an r2dist job (ray job submit --runtime-env cluster/runtime_env.yaml),
# for both cluster definitions: kuberay.yaml and ray_up.yaml mount the shared
# volume at /data on every node, the head included.
# The working directory is the repository: the job and every actor import this
# checkout of r2dist. Large files stay out of the upload (.gitignore is honoured
# too): the checkout's own outputs/ and data/ directories never travel. A job
# runs inside its unpacked copy on the head, so give the run's paths on /data
# (output_dir=/data/outputs/..., data.train_path=/data/..., model.name_or_path=/data/...):
# a relative path would land in that temporary copy, seen by no other node.
working_dir: .
excludes: ["outputs/", "data/", "runs/", "wandb/", ".git/", "*.safetensors"]
env_vars:
  TOKENIZERS_PARALLELISM: "false"
  HF_HOME: /data/hf  # hub downloads on the shared volume (both cluster files mount /data), once per cluster
  NCCL_DEBUG: WARN
# wandb: no WANDB_MODE here, as it would override the recipe's logging.wandb_mode
# (the tracker reads the variable first). The default, offline, writes the run to
# OUTPUT_DIR/wandb on /data (`wandb sync` it from any machine). To log live, add
# logging.wandb_mode=online to the command and give the head, where the job driver
# logs, a WANDB_API_KEY: kuberay.yaml reads it from the Secret r2dist-wandb; on
# `ray up`, `ray exec cluster/ray_up.yaml "wandb login $WANDB_API_KEY"` once.
# Without a key an online run fails at its start.

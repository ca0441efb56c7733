# The runtime_env of an r2dist job (ray job submit --runtime-env cluster/runtime_env.yaml).
# The working directory is the repository: the job and every actor import this
# checkout of r2dist. Large files stay out of the upload (.gitignore is honoured too).
working_dir: .
excludes: ["outputs/", "data/", "runs/", "wandb/", ".git/", "*.safetensors"]
env_vars:
  WANDB_MODE: online
  TOKENIZERS_PARALLELISM: "false"
  HF_HOME: /data/hf  # model downloads on the shared volume, once per cluster
  NCCL_DEBUG: WARN

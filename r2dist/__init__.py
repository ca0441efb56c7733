"""Reasoning driving VLMs trained with GRPO: local and Ray runtimes."""

"""Weight transfer from the learner to the rollout engines.

The shape follows vLLM 0.34's RL weight-transfer API (``vllm.distributed.weight_transfer``):
a *sender* on every learner rank (rank 0 drives the transfer, the others join
its ZeRO-3 gathers) talks to the engines through a *client* with four calls:
``init_weight_transfer_engine``, ``start_weight_update``, ``update_weights``
(one per chunk) and ``finish_weight_update``. On GPUs the senders are vLLM's own
(``nccl`` when learner and engines have their own GPUs, ``ipc`` when a learner
rank shares its GPU with an engine); the CPU backends here are r2dist's, for the
HF engine: ``broadcast`` (gloo) and ``shm`` (files in shared memory, the CPU
stand-in for CUDA IPC in the rehearsal of a colocated layout).

r2dist adds only weight versions: every sync carries one, an engine refuses a
version that is not newer than the one it holds, and a rollout worker refuses
to generate for a version other than the controller's. Nothing here imports
``r2dist.runtime`` or ``r2dist.rollout``: both import this package.
"""

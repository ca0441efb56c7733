"""One GRPO step's rows over ``build_world(n=4)``'s samples, shared by the learner tests:
four responses of uneven length (one of a single token), so plans pad and split them."""

from __future__ import annotations

import torch

from r2dist.workers.learner import GRPOBatch

IDS = ["s0", "s1", "s2", "s3"]
BATCH = GRPOBatch("train", IDS, [[120, 130, 140, 7], [150], [160, 170, 180, 190, 200], [210, 7]])
ADVANTAGES = torch.tensor([1.0, -0.5, 0.25, -0.75])

"""User rewards that misbehave on cue, for the reward-pool tests (imported by Ray actors).

A response containing ``RAISE`` makes the call raise; ``SLEEP`` makes it hang
far past any test timeout. Anything else is scored by the built-in reward.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

from r2dist.config import RewardConfig
from r2dist.data.schema import Sample
from r2dist.rewards.loader import PhysicsReward


def flaky(responses: Sequence[str], samples: Sequence[Sample]):
    if any("RAISE" in r for r in responses):
        raise RuntimeError("reward function failed on purpose")
    if any("SLEEP" in r for r in responses):
        time.sleep(600)
    return PhysicsReward(RewardConfig())(responses, samples)

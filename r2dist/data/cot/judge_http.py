"""The URL validator: an LLM judge scores a chain 0-10; keep it at or above a threshold.

The paper's validator model drops chains with factual or logical errors; the
judge sees what the teacher saw (image, past status, true answer) plus the chain.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

from r2dist.data.cot.http_client import ChatClient, EndpointError, image_part
from r2dist.data.prompts import annotator_information, format_waypoints
from r2dist.data.schema import Sample

JUDGE_PROMPT = """You are checking a chain of thought written for a driving trajectory planning task.
Inputs the author saw: the front camera image, this past vehicle status and the true answer.

{information}
True answer (6 waypoints at 0.5 s steps for 3 s, ego frame, x forward, y left, metres): {answer}

The chain to check:
<<<
{response}
>>>

Check every stated number against the inputs (past positions, speeds, accelerations),
the arithmetic (averages, predictions), the claims about the image (direction, obstacles,
traffic signal), the logic of the safety checks and whether the final answer equals the
true answer. Score 10 for a chain with no factual or logical error, 0 for one that is wrong
throughout. Reply with JSON only: {{"score": N, "reason": "one sentence"}}"""

_JSON_RE = re.compile(r"\{.*\}", re.DOTALL)


def judge_prompt(sample: Sample, response: str, decimals: int = 2) -> str:
    return JUDGE_PROMPT.format(
        information=annotator_information(sample, decimals),
        answer=format_waypoints(sample.future, decimals),
        response=response,
    )


def parse_verdict(reply: str) -> tuple[float, str]:
    """(score, reason) from the judge's JSON reply (tolerating text around it)."""
    m = _JSON_RE.search(reply)
    try:
        obj = json.loads(m.group()) if m else None
    except json.JSONDecodeError:
        obj = None
    score = obj.get("score") if isinstance(obj, dict) else None
    if isinstance(score, bool) or not isinstance(score, (int, float)) or not math.isfinite(score):
        raise EndpointError(f'judge reply is not {{"score": N, "reason": ...}}: {reply[:120]!r}')
    if not 0 <= score <= 10:
        raise EndpointError(f"judge score {score} outside 0-10")
    return float(score), str(obj.get("reason", ""))


class HttpJudge:
    """Validator callable: (sample, image, mime, response) -> (keep, reason)."""

    def __init__(
        self, client: ChatClient, threshold: float = 7.0, decimals: int = 2, max_tokens: int = 512
    ) -> None:
        self.client, self.threshold, self.decimals = client, threshold, decimals
        self.params: dict[str, Any] = {"temperature": 0.0, "max_tokens": max_tokens}

    def __call__(self, sample: Sample, image: bytes, mime: str, response: str) -> tuple[bool, str]:
        text = judge_prompt(sample, response, self.decimals)
        content = [image_part(image, mime), {"type": "text", "text": text}]
        reply = self.client.complete([{"role": "user", "content": content}], **self.params)
        score, reason = parse_verdict(reply)
        if score >= self.threshold:
            return True, f"judge score {score:g}"
        return False, f"judge score {score:g} < {self.threshold:g}: {reason}"

"""The URL teacher: a VLM behind a chat-completions endpoint writes the chain.

It gets the paper's appendix prompt ("Detailed Prompts to Generate CoT Data")
filled with the sample's instruction, past status, task and true answer, plus the
image; the answer is given so that the chain explains the recorded future rather
than guessing one (docs/method.md §2).
"""

from __future__ import annotations

import re
from typing import Any

from r2dist.data.cot.http_client import ChatClient, image_part
from r2dist.data.prompts import (
    INSTRUCTION,
    PREDICTION_TASK,
    annotator_information,
    format_response,
    format_waypoints,
)
from r2dist.data.schema import Sample
from r2dist.driving.answer import strict_response

HTTP_STYLES = ("full", "no_reflection", "no_structure")
_THINK_RE = re.compile(r"<think>(.*?)</think>", re.DOTALL)

_PREAMBLE = """### Prompt:
You are given an image, a driving-related question, and its answer. Generate a four-stage reasoning process with explicit mathematical modeling and self-validation. Engage in an internal dialogue using expressions such as 'let me think', 'wait', 'Hmm', 'oh, I see', 'let's break it down', etc, or other natural language thought expressions. It's encouraged to include self-reflection or verification in the reasoning process.

### Input Format:
- System Instructions: {original_task}
- Past Vehicle Status: {original_information}
- Prediction Task: {original_problem}
- Answer: {original_solution}
"""

_SECTIONS = (
    """### 1. Visual Analysis
"Image analysis results:
- Vehicle's intended direction: Left turn (steering wheel angle: \\theta rad)
- Obstacles ahead:
  * Car detected ahead (moving right/left/straight)
  * Pedestrian crossing road (left/right side)
- Traffic signal: signal_status detected (red / green / yellow)"
""",
    """### 2. Motion Modeling
"Using historical data in Past Vehicle Status with N time points:
$t_1: [x=x_1, y=y_1], v=v_1m/s, a=(a_{x_1}, a_{y_1})m/s^2$
$t_2: [x=x_2, y=y_2], v=v_2m/s, a=(a_{x_2}, a_{y_2})m/s^2$
...
$t_n: [x=x_n, y=y_n], v=v_nm/s, a=(a_{x_n}, a_{y_n})m/s^2$

Calculations:
- Average acceleration:
  $a_{x_{avg}} = (\\sum a_{x_i})/N = a_{x_{avg}}m/s^2 $
  $a_{y_{avg}} = (\\sum a_{y_i})/N = a_{y_{avg}}m/s^2 $
- Velocity prediction:
  $v_x = v_n + a_{x_{avg}} \\times \\delta_t = v_{t0} + a_{x_{avg}} \\times \\delta_t $
  $v_y = v_n + a_{y_{avg}} \\times \\delta_t = v_{t0} + a_{y_{avg}} \\times \\delta_t $
- Position prediction:
  $x(t+1) = x_n + v_x \\times \\delta_t + 0.5 \\times a_{x_{avg}} \\times \\delta_t^2 $
  $y(t+1) = y_n + v_y \\times \\delta_t + 0.5 \\times a_{y_{avg}} \\times \\delta_t^2 $
- Lateral offset: $\\delta_y = v \\times tan(\\theta) = v_{t0} \\times tan(\\theta) $
""",
    """### 3. Logical Deductions
"Safety check:
- If following this trajectory, will the vehicle:
  * Run a red light? $\\rightarrow$ yes/no
  * Collide with car ahead? $\\rightarrow$ yes/no
  * Hit pedestrian crossing? $\\rightarrow$ yes/no
- Conclusion: recommended_action (e.g., 'Stop immediately', 'Reduce speed to 5m/s')"
""",
    """### 4. Self-Reflection Validation
"Validation:
- Assumption check:
  * Predicted position (x=x_pred, y=y_pred) requires average speed of v m/s
  * Is this speed achievable with vehicle's acceleration history? $\\rightarrow$ yes/no
- Adjustment:
  * If not feasible $\\rightarrow$ Modify trajectory by reducing speed or increasing stopping distance"
""",
)

_NO_STRUCTURE = (
    "Write the same content (visual analysis, motion modeling with the average "
    "acceleration as ax_avg and ay_avg, logical deductions, self-reflection) as one "
    "continuous reasoning, without numbered sections or headings.\n"
)


def teacher_prompt(sample: Sample, decimals: int = 2, style: str = "full") -> str:
    """The appendix prompt for ``sample``, with the output format of ``style``."""
    if style not in HTTP_STYLES:
        raise ValueError(f"the URL teacher writes styles {HTTP_STYLES}, not {style!r}")
    information = annotator_information(sample, decimals)
    answer = format_waypoints(sample.future, decimals)
    filled = (
        _PREAMBLE.replace("{original_task}", INSTRUCTION)
        .replace("{original_information}", information)
        .replace("{original_problem}", PREDICTION_TASK)
        .replace("{original_solution}", answer)
    )
    if style == "no_structure":
        body = _NO_STRUCTURE
    else:
        body = "\n".join(_SECTIONS[: 3 if style == "no_reflection" else 4])
    reply_format = (
        f"\nQuote numbers with {decimals} decimals, as in the input. Reply in exactly this "
        f"form: <think>YOUR REASONING</think><answer>{answer}</answer>"
    )
    return f"{filled}\n### Output Format:\n{body}{reply_format}"


def teacher_messages(
    sample: Sample, image: bytes, mime: str, decimals: int = 2, style: str = "full"
) -> list[dict[str, Any]]:
    content = [
        image_part(image, mime),
        {"type": "text", "text": teacher_prompt(sample, decimals, style)},
    ]
    return [{"role": "user", "content": content}]


def as_response(reply: str, sample: Sample, decimals: int) -> str:
    """The teacher's reply as a full response.

    A reply that states an answer is kept as is, so the validator checks that
    answer (a malformed one fails the format check); a reply with reasoning only
    is put in front of the true answer.
    """
    text = reply.strip()
    if "<answer>" in text or strict_response(text) is not None:
        return text
    m = _THINK_RE.search(text)
    return format_response(m.group(1).strip() if m else text, sample.future, decimals)


class HttpTeacher:
    """Teacher callable: (sample, image bytes, mime) -> full response text."""

    def __init__(
        self,
        client: ChatClient,
        decimals: int = 2,
        style: str = "full",
        temperature: float = 0.7,
        max_tokens: int = 4096,
    ) -> None:
        if style not in HTTP_STYLES:
            raise ValueError(f"the URL teacher writes styles {HTTP_STYLES}, not {style!r}")
        self.client, self.decimals, self.style = client, decimals, style
        self.params = {"temperature": temperature, "max_tokens": max_tokens}

    def __call__(self, sample: Sample, image: bytes, mime: str) -> str:
        messages = teacher_messages(sample, image, mime, self.decimals, self.style)
        return as_response(self.client.complete(messages, **self.params), sample, self.decimals)

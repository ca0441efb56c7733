"""A minimal OpenAI-compatible chat-completions client on the standard library.

Teachers and judges are long batch jobs against endpoints that time out, throttle
and restart (a vLLM server, a hosted API), so every call retries transient
failures with capped exponential backoff and seeded jitter, and reports a final
failure as ``EndpointError`` for the caller to record, never as a crash.
"""

from __future__ import annotations

import base64
import http.client
import json
import os
import random
import threading
import time
import urllib.error
import urllib.request
from typing import Any

_RETRY_STATUS = {408, 409, 429}  # plus every 5xx


class EndpointError(RuntimeError):
    """The endpoint did not give a usable reply after all attempts."""


def chat_url(url: str) -> str:
    """Accept a base (``http://host:8000/v1``) or the full ``.../chat/completions`` URL."""
    if not url.startswith(("http://", "https://")):
        raise ValueError(f"expected an http(s) URL, got {url!r}")
    url = url.rstrip("/")
    return url if url.endswith("/chat/completions") else url + "/chat/completions"


def image_part(image: bytes, mime: str) -> dict[str, Any]:
    """An ``image_url`` content part carrying the image as a base64 data URL."""
    data = base64.b64encode(image).decode("ascii")
    return {"type": "image_url", "image_url": {"url": f"data:{mime};base64,{data}"}}


class ChatClient:
    """POST chat completions; thread-safe (one instance serves a thread pool)."""

    def __init__(
        self,
        url: str,
        model: str,
        *,
        api_key: str | None = None,
        timeout: float = 120.0,
        retries: int = 3,
        backoff: float = 1.0,
        max_backoff: float = 30.0,
        seed: int = 0,
    ) -> None:
        self.url = chat_url(url)
        self.model = model
        self.api_key = api_key
        self.timeout = timeout
        self.retries = retries
        self.backoff = backoff
        self.max_backoff = max_backoff
        self._rng = random.Random(seed)
        self._rng_lock = threading.Lock()

    @classmethod
    def from_env(
        cls, url: str, model: str, api_key_env: str = "OPENAI_API_KEY", **kw: Any
    ) -> ChatClient:
        """The key is read from ``api_key_env`` if set (local servers need none)."""
        return cls(url, model, api_key=os.environ.get(api_key_env) or None, **kw)

    def complete(self, messages: list[dict[str, Any]], **params: Any) -> str:
        """The reply text of the first choice; raises EndpointError when all tries fail."""
        body = json.dumps({"model": self.model, "messages": messages, **params}).encode()
        errors = []
        for attempt in range(self.retries + 1):
            if attempt:
                time.sleep(self._delay(attempt))
            try:
                return _content(self._post(body))
            except _Retryable as e:
                errors.append(str(e))
            except _Fatal as e:
                raise EndpointError(str(e)) from None
        tries = self.retries + 1
        raise EndpointError(f"{tries} attempt{'s' * (tries > 1)} failed; last: {errors[-1]}")

    def _delay(self, attempt: int) -> float:
        with self._rng_lock:
            jitter = 1.0 + self._rng.random()
        return min(self.max_backoff, self.backoff * 2 ** (attempt - 1)) * jitter

    def _post(self, body: bytes) -> Any:
        headers = {"Content-Type": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        req = urllib.request.Request(self.url, data=body, headers=headers, method="POST")
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as resp:
                raw = resp.read()
        except urllib.error.HTTPError as e:
            detail = e.read()[:200].decode("utf-8", "replace")
            err = f"HTTP {e.code} from {self.url}: {detail}"
            raise (_Retryable if e.code >= 500 or e.code in _RETRY_STATUS else _Fatal)(
                err
            ) from None
        except (
            TimeoutError,
            urllib.error.URLError,
            ConnectionError,
            http.client.HTTPException,
        ) as e:
            reason = getattr(e, "reason", e)
            if isinstance(reason, TimeoutError):
                raise _Retryable(f"{self.url} timed out (timeout {self.timeout}s)") from None
            raise _Retryable(f"request to {self.url} failed: {reason!r}") from None
        try:
            return json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise _Retryable(f"reply from {self.url} is not JSON: {raw[:100]!r}") from None


class _Retryable(Exception):
    pass


class _Fatal(Exception):
    pass


def _content(reply: Any) -> str:
    try:
        content = reply["choices"][0]["message"]["content"]
    except (KeyError, IndexError, TypeError):
        raise _Retryable("malformed reply: no choices[0].message.content") from None
    if isinstance(content, list):  # some servers return content parts
        content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
    if not isinstance(content, str) or not content.strip():
        raise _Retryable("empty reply content")
    return content

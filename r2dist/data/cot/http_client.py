"""An OpenAI-compatible chat-completions client on httpx, careful with credentials.

Teachers and judges are long batch jobs against endpoints that time out, throttle
and restart (a vLLM server, a hosted API), so every call retries transient
failures with capped exponential backoff and seeded jitter, and reports a final
failure as ``EndpointError`` for the caller to record, never as a crash.

Credentials (the API key; a ``user:password@`` in the URL) go to the endpoint's
own origin (scheme, host, port) only: a redirect to any other origin is refused
before a byte is sent there (httpx would drop the Authorization header on such
a redirect, but not the body, which carries the image). Every message the
client writes, and so every ``failed.jsonl`` line and log, names the URL without
its credentials or query string and never quotes a secret.
"""

from __future__ import annotations

import base64
import json
import os
import random
import threading
import time
from typing import Any
from urllib.parse import parse_qsl, urlsplit, urlunsplit

import httpx

_RETRY_STATUS = {408, 409, 429}  # plus every 5xx
_HIDDEN = "***"


class EndpointError(RuntimeError):
    """The endpoint did not give a usable reply after all attempts."""


def chat_url(url: str) -> str:
    """Accept a base (``http://host:8000/v1``) or the full ``.../chat/completions`` URL."""
    if not url.startswith(("http://", "https://")):
        raise ValueError(f"expected an http(s) URL, got {redact_url(url)!r}")
    parts = urlsplit(url)
    path = parts.path.rstrip("/")
    if not path.endswith("/chat/completions"):
        path += "/chat/completions"
    return urlunsplit(parts._replace(path=path, fragment=""))


def redact_url(url: str) -> str:
    """``url`` without its user info and query string: fit to be written down."""
    parts = urlsplit(url)
    userinfo, _, hostport = parts.netloc.rpartition("@")
    netloc = f"{_HIDDEN}@{hostport}" if userinfo else hostport
    query = _HIDDEN if parts.query else ""
    return urlunsplit((parts.scheme, netloc, parts.path, query, ""))


def _basic(username: str | None, password: str | None) -> str | None:
    """The Basic credentials httpx derives from a URL's user info (to hide them too)."""
    if not (username or password):
        return None
    return base64.b64encode(f"{username or ''}:{password or ''}".encode()).decode()


def _origin(url: httpx.URL) -> tuple[str, str, int | None]:
    default = {"http": 80, "https": 443}.get(url.scheme)
    return url.scheme, url.host, url.port or default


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
        self.shown_url = redact_url(self.url)
        self.model = model
        self.api_key = api_key
        self.timeout = timeout
        self.retries = retries
        self.backoff = backoff
        self.max_backoff = max_backoff
        self._rng = random.Random(seed)
        self._rng_lock = threading.Lock()
        parts = urlsplit(self.url)
        query_values = [v for _, v in parse_qsl(parts.query)]
        basic = _basic(parts.username, parts.password)  # what httpx sends for URL user info
        secrets = (api_key, parts.username, parts.password, basic, *query_values)
        self._secrets = [s for s in secrets if s and len(s) >= 4]
        self._origin = _origin(httpx.URL(self.url))
        # trust_env=False: no proxy, netrc or certificate settings from the environment
        # change where requests go or which credentials they carry.
        self._http = httpx.Client(
            timeout=timeout,
            follow_redirects=True,
            max_redirects=5,
            trust_env=False,
            event_hooks={"request": [self._same_origin]},
        )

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

    def _same_origin(self, request: httpx.Request) -> None:
        """httpx's request hook: refuse (before sending) any request that left the origin."""
        if _origin(request.url) != self._origin:
            raise _Fatal(
                f"{self.shown_url} redirected to another origin, {redact_url(str(request.url))}; "
                "not followed, so neither the key nor the data leave the endpoint's origin "
                "(give the final URL instead)"
            )

    def _scrub(self, text: str) -> str:
        """``text`` (a server's reply, an exception) with every secret of this client hidden."""
        for secret in self._secrets:
            text = text.replace(secret, _HIDDEN)
        return text

    def _post(self, body: bytes) -> Any:
        headers = {"Content-Type": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        try:
            resp = self._http.post(self.url, content=body, headers=headers)
        except httpx.TimeoutException:
            raise _Retryable(f"{self.shown_url} timed out (timeout {self.timeout}s)") from None
        except (httpx.TooManyRedirects, httpx.UnsupportedProtocol) as e:
            raise _Fatal(f"request to {self.shown_url} failed: {self._scrub(str(e))}") from None
        except httpx.TransportError as e:
            reason = self._scrub(f"{type(e).__name__}: {e}")
            raise _Retryable(f"request to {self.shown_url} failed: {reason}") from None
        if resp.status_code >= 300:
            detail = self._scrub(resp.text[:200])
            err = f"HTTP {resp.status_code} from {self.shown_url}: {detail}"
            retry = resp.status_code >= 500 or resp.status_code in _RETRY_STATUS
            raise (_Retryable if retry else _Fatal)(err)
        try:
            return resp.json()
        except (json.JSONDecodeError, UnicodeDecodeError):
            raw = self._scrub(resp.text[:100])
            raise _Retryable(f"reply from {self.shown_url} is not JSON: {raw!r}") from None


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

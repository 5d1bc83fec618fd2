"""An OpenAI-compatible chat-completions judge (hosted APIs, vLLM, Ollama, llama.cpp), standard library only.

``POST {base_url}/chat/completions`` with a system-free single user message holding the versioned prompt
and the renders as ``image_url`` parts (PNG data URLs): one contact sheet (``images: grid``, views as rows
and frames as columns) or one image per view and frame (``images: frames``).

Robustness, all from the config:

* ``concurrency`` requests in flight at once (a thread pool);
* ``timeout_s``: a deadline for each request as a whole (connect, headers and body); a reply not complete by
  then is a retryable failure; redirects are never followed (a 3xx fails the clip), so the key goes to
  ``base_url``'s host only;
* ``max_retries`` retries on 429, 5xx, timeouts and connection errors, waiting ``backoff_s * 2**attempt``
  (capped at ``max_backoff_s``) times a random jitter in [0.5, 1.5), or the server's ``Retry-After`` when it
  sends one (also capped); any other 4xx fails at once;
* ``parse_retries`` more requests when the answer does not parse (:mod:`mobjaverse_pipelines.vlm.answer`), then the
  verdict is ``vlm_unparseable`` (stored; the stage sends the clip to review);
* ``request_budget``: the most HTTP requests this judge makes (retries included); past it, clips get a
  non-final verdict ``vlm_budget_exhausted`` that is not stored, so a rerun with a larger budget asks.

The key is read from the environment variable named by ``api_key_env`` (never from the config file);
local servers need none.
"""

from __future__ import annotations

import base64
import io
import json
import logging
import os
import random
import threading
import time
import urllib.error
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from mobjaverse.render import contact_sheet

from .. import http_post
from ..http_post import ReplyTooLarge, json_headers
from .answer import UNPARSEABLE, Unparseable, parse_answer
from .judges import Judge, JudgeRequest, Verdict, load_prompt

log = logging.getLogger(__name__)

RETRY_STATUS = {408, 409, 425, 429, 500, 502, 503, 504}
MAX_REPLY_BYTES = 4 << 20


class BudgetExhausted(RuntimeError):
    pass


class RequestFailed(RuntimeError):
    pass


def png_data_url(image: np.ndarray) -> str:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG", optimize=False)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


class OpenAIJudge(Judge):
    """See the module docstring for every option."""

    name = "openai"

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000/v1",
        model: str = "default",
        api_key_env: str | None = "OPENAI_API_KEY",
        prompt: str = "filter_v1",
        images: str = "grid",
        concurrency: int = 4,
        timeout_s: float = 60.0,
        max_retries: int = 4,
        backoff_s: float = 1.0,
        max_backoff_s: float = 30.0,
        parse_retries: int = 2,
        request_budget: int | None = None,
        temperature: float = 0.0,
        max_tokens: int = 300,
        json_mode: bool = False,
        max_image_side: int = 1536,
        seed: int = 0,
    ):
        if images not in ("grid", "frames"):
            raise ValueError(f"images must be grid or frames, got {images!r}")
        if concurrency < 1:
            raise ValueError("concurrency must be at least 1")
        self.url = base_url.rstrip("/") + "/chat/completions"
        self.model = model
        self.api_key = os.environ.get(api_key_env) if api_key_env else None
        self.prompt = load_prompt(prompt)
        self.prompt_version = self.prompt.version
        self.images, self.concurrency, self.timeout_s = images, concurrency, timeout_s
        self.max_retries, self.backoff_s, self.max_backoff_s = max_retries, backoff_s, max_backoff_s
        self.parse_retries, self.budget = parse_retries, request_budget
        self.temperature, self.max_tokens, self.json_mode = temperature, max_tokens, json_mode
        self.max_image_side = max_image_side
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self.requests_made = 0
        self.sleep = time.sleep  # tests may replace it

    # -- one request -------------------------------------------------------------------------------
    def messages(self, request: JudgeRequest) -> list[dict]:
        c = request.clip
        k, m = request.rgb.shape[:2]
        if self.images == "grid":
            imgs = [contact_sheet(request.rgb, max_side=self.max_image_side)]
            layout = f"one image, a grid of {k} rows by {m} columns"
        else:
            imgs = [request.rgb[v, f] for v in range(k) for f in range(m)]
            layout = f"{k * m} images, {m} frames of view 1, then {m} of view 2, and so on ({k} views)"
        text = self.prompt.render(
            layout=layout,
            clip_id=c.clip_id,
            num_frames=c.motion.num_frames,
            fps=f"{c.motion.fps:g}",
            num_joints=c.skeleton.num_joints,
        )
        parts = [{"type": "text", "text": text}]
        parts += [{"type": "image_url", "image_url": {"url": png_data_url(im)}} for im in imgs]
        return [{"role": "user", "content": parts}]

    def _reserve(self) -> None:
        with self._lock:
            if self.budget is not None and self.requests_made >= self.budget:
                raise BudgetExhausted(f"request budget of {self.budget} spent")
            self.requests_made += 1

    def _delay(self, attempt: int, retry_after: str | None) -> float:
        if retry_after:
            try:
                return min(self.max_backoff_s, max(0.0, float(retry_after)))
            except ValueError:
                pass
        with self._lock:
            jitter = 0.5 + self._rng.random()
        return min(self.max_backoff_s, self.backoff_s * 2**attempt) * jitter

    def post(self, body: dict) -> str:
        """The assistant's text for one chat request, retrying transport failures (see the module docstring)."""
        data = json.dumps(body).encode()
        headers = json_headers(self.api_key)
        last = ""
        for attempt in range(self.max_retries + 1):
            self._reserve()
            retry_after = None
            try:
                try:
                    payload = http_post.post(self.url, data, headers, self.timeout_s, MAX_REPLY_BYTES)
                except ReplyTooLarge as e:
                    raise RequestFailed(str(e)) from None
                try:
                    reply = json.loads(payload)
                    content = reply["choices"][0]["message"]["content"]
                except (ValueError, KeyError, IndexError, TypeError, RecursionError):
                    # a 200 whose body is not a chat completion (or nests deeper than the decoder goes): the
                    # answer is unusable, like a malformed one
                    return payload[:2000].decode("utf-8", "replace")
                if content is None:
                    return ""
                if not isinstance(content, str):
                    return f"the reply's message content is a JSON {type(content).__name__}, not text"
                return content
            except urllib.error.HTTPError as e:
                if e.code not in RETRY_STATUS:
                    detail = e.read(300).decode("utf-8", "replace")
                    raise RequestFailed(f"HTTP {e.code} from {self.url}: {detail}") from None
                retry_after = e.headers.get("Retry-After") if e.headers else None
                last = f"HTTP {e.code}"
            except (urllib.error.URLError, TimeoutError, ConnectionError, OSError) as e:
                last = f"{type(e).__name__}: {getattr(e, 'reason', e)}"
            if attempt < self.max_retries:
                wait = self._delay(attempt, retry_after)
                log.info("VLM request failed (%s); retry %d in %.2f s", last, attempt + 1, wait)
                self.sleep(wait)
        raise RequestFailed(f"{self.max_retries + 1} attempts failed, last: {last}")

    def judge(self, request: JudgeRequest) -> Verdict:
        t0 = time.perf_counter()
        body = {
            "model": self.model,
            "messages": self.messages(request),
            "temperature": self.temperature,
            "max_tokens": self.max_tokens,
        }
        if self.json_mode:
            body["response_format"] = {"type": "json_object"}
        base = {
            "clip_id": request.clip_id,
            "judge": self.name,
            "model": self.model,
            "prompt_version": self.prompt_version,
        }
        text, why = None, ""
        for attempt in range(self.parse_retries + 1):
            try:
                text = self.post(body)
            except BudgetExhausted as e:
                return Verdict(
                    **base,
                    label="vlm_budget_exhausted",
                    rationale=str(e),
                    final=False,
                    attempts=attempt + 1,
                    elapsed_s=time.perf_counter() - t0,
                )
            except RequestFailed as e:
                return Verdict(
                    **base,
                    label="vlm_error",
                    rationale=str(e),
                    final=False,
                    attempts=attempt + 1,
                    elapsed_s=time.perf_counter() - t0,
                )
            try:
                a = parse_answer(text)
            except Unparseable as e:
                why = str(e)
            except Exception as e:  # a parser bug on one reply is that clip's unparseable answer, no more
                why = f"{type(e).__name__}: {e}"[:300]
            else:
                return Verdict(
                    **base,
                    label=a.label,
                    confidence=a.confidence,
                    rationale=a.rationale,
                    category=a.category,
                    raw_answer=text[:4000],
                    attempts=attempt + 1,
                    elapsed_s=time.perf_counter() - t0,
                )
            log.info("%s: unparseable answer (%s), attempt %d", request.clip_id, why, attempt + 1)
        why = f"unparseable after {self.parse_retries + 1} answers: {why}"
        return Verdict(
            **base,
            label=UNPARSEABLE,
            rationale=why,
            raw_answer=None if text is None else text[:4000],
            attempts=self.parse_retries + 1,
            elapsed_s=time.perf_counter() - t0,
        )

    def judge_many(
        self, requests: list[JudgeRequest], on_verdict: Callable[[Verdict], None] | None = None
    ) -> list[Verdict]:
        """Up to ``concurrency`` requests in flight; verdicts in the order of ``requests``."""
        if not requests:
            return []
        lock = threading.Lock()

        def one(r):
            try:
                v = self.judge(r)
            except Exception as e:  # one clip's failure never cancels the others nor relabels their verdicts
                log.warning("%s: judge failed: %s", r.clip_id, e, exc_info=True)
                v = Verdict(
                    clip_id=r.clip_id,
                    judge=self.name,
                    model=self.model,
                    prompt_version=self.prompt_version,
                    label="vlm_error",
                    rationale=f"{type(e).__name__}: {e}"[:500],
                    final=False,
                )
            if on_verdict is not None:
                with lock:
                    on_verdict(v)
            return v

        with ThreadPoolExecutor(max_workers=min(self.concurrency, len(requests))) as pool:
            return list(pool.map(one, requests))

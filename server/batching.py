"""Dynamic batching of /v1/predict requests.

One thread owns the model for these requests. It takes the first waiting
window, then gathers more for at most ``max_wait_s`` (or until ``max_batch``
are there) and runs them as one batch. Requests that arrive together thus share
one forward pass; a lone request waits ``max_wait_s`` at most. The queue is
bounded: a full one refuses at once (the route answers 429), never hangs.

Every request learns the batch it rode in (``batch_id``, ``batch_size``); the
counts feed ``GET /v1/metrics``, with the predictor's frame-feature cache's
(frames seen again are not encoded again: ``Predictor(feature_cache=N)``).
"""

from __future__ import annotations

import queue
import threading
import time
from collections import Counter
from concurrent.futures import Future
from dataclasses import dataclass

import torch

from mtnet.predict import Predictor


class Busy(Exception):
    """The predict queue is full."""


@dataclass
class BatchResult:
    forces: object  # (N, 3) numpy
    contact_prob: object  # (S,)
    batch_id: int
    batch_size: int


class Batcher:
    def __init__(self, predictor: Predictor, max_batch: int = 8, max_wait_s: float = 0.005, capacity: int = 64, throttle_s: float = 0.0):
        self.p = predictor
        self.max_batch, self.max_wait_s = max_batch, max_wait_s
        self.throttle_s = throttle_s  # a pause after each batch: lets a test fill the queue
        self._q: queue.Queue = queue.Queue(maxsize=capacity)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="predict-batcher", daemon=True)
        self.batches = 0
        self.requests = 0
        self.sizes: Counter[int] = Counter()
        self._lock = threading.Lock()

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)

    def submit(self, window: torch.Tensor) -> Future:
        """``window``: (K, 3, H, W) uint8, preprocessed. -> a Future of :class:`BatchResult`."""
        fut: Future = Future()
        try:
            self._q.put_nowait((window, fut))
        except queue.Full:
            raise Busy(f"{self._q.maxsize} predictions are waiting already") from None
        return fut

    @property
    def waiting(self) -> int:
        return self._q.qsize()

    def stats(self) -> dict:
        with self._lock:
            return {
                "requests": self.requests,
                "batches": self.batches,
                "batch_sizes": {str(k): v for k, v in sorted(self.sizes.items())},
                "max_batch": self.max_batch,
                "max_wait_ms": self.max_wait_s * 1000,
                "waiting": self.waiting,
                "feature_cache": self.p.cache.stats() if self.p.cache is not None else None,
            }

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                first = self._q.get(timeout=0.2)
            except queue.Empty:
                continue
            items = [first]
            deadline = time.monotonic() + self.max_wait_s
            while len(items) < self.max_batch:
                left = deadline - time.monotonic()
                try:
                    items.append(self._q.get(timeout=left) if left > 0 else self._q.get_nowait())
                except queue.Empty:
                    break
            self._run(items)
            if self.throttle_s:
                self._stop.wait(self.throttle_s)

    def _run(self, items) -> None:
        with self._lock:
            self.batches += 1
            batch_id = self.batches
            self.requests += len(items)
            self.sizes[len(items)] += 1
        try:
            pred = self.p.predict_windows(torch.stack([w for w, _ in items]))
        except Exception as exc:  # noqa: BLE001 - hand any error to every waiting request
            for _, fut in items:
                fut.set_exception(exc)
            return
        for i, (_, fut) in enumerate(items):
            fut.set_result(BatchResult(pred.forces[i], pred.contact_prob[i], batch_id, len(items)))

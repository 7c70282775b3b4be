"""Token buckets for the control and login endpoints, one bucket per key (user or client address)."""

from __future__ import annotations

import threading
import time


class RateLimiter:
    """Allow `rate_per_s` requests per key on average, with bursts up to `burst`; thread-safe."""

    def __init__(self, rate_per_s: float, burst: int, clock=time.monotonic):
        if rate_per_s <= 0 or burst < 1:
            raise ValueError(f"rate_per_s must be > 0 and burst >= 1, got {rate_per_s}, {burst}")
        self.rate_per_s = rate_per_s
        self.burst = burst
        self._clock = clock
        self._buckets: dict[str, tuple[float, float]] = {}  # key -> (tokens, t_last)
        self._lock = threading.Lock()
        self.refused = 0

    def allow(self, key: str) -> bool:
        """Take one token for key; False (and counted) when the bucket is empty."""
        now = self._clock()
        with self._lock:
            tokens, t_last = self._buckets.get(key, (float(self.burst), now))
            tokens = min(float(self.burst), tokens + (now - t_last) * self.rate_per_s)
            if tokens < 1.0:
                self._buckets[key] = (tokens, now)
                self.refused += 1
                return False
            self._buckets[key] = (tokens - 1.0, now)
            return True

    def retry_after_s(self, key: str) -> float:
        """Seconds until key has a token again (0 when it has one now)."""
        now = self._clock()
        with self._lock:
            tokens, t_last = self._buckets.get(key, (float(self.burst), now))
        tokens = min(float(self.burst), tokens + (now - t_last) * self.rate_per_s)
        return max(0.0, (1.0 - tokens) / self.rate_per_s)

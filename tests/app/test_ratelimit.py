from __future__ import annotations

from app.ratelimit import RateLimiter


def test_limit_per_address_in_a_sliding_window() -> None:
    limiter = RateLimiter(per_minute=3)
    assert [limiter.allow("1.2.3.4", now=t)[0] for t in (0, 1, 2)] == [True, True, True]
    allowed, retry_after = limiter.allow("1.2.3.4", now=3)
    assert not allowed and retry_after == 57
    # Another address has its own budget.
    assert limiter.allow("5.6.7.8", now=3)[0]
    # Once the first hit leaves the window, one more is allowed.
    assert limiter.allow("1.2.3.4", now=60.5)[0]
    assert not limiter.allow("1.2.3.4", now=60.6)[0]


def test_zero_turns_the_limit_off() -> None:
    limiter = RateLimiter(per_minute=0)
    assert all(limiter.allow("1.2.3.4", now=0)[0] for _ in range(1000))

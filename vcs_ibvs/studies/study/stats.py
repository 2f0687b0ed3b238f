"""
The study's statistics: Wilson score intervals, McNemar's exact test, quantiles that skip NaN.

Wilson (1927): the interval of a binomial proportion that keeps its coverage near 0 and 1,
where the normal (Wald) interval collapses. McNemar's exact test: of n discordant pairs
(one method succeeded, the other failed), b went one way; under the null hypothesis
(the methods' success rates are equal) b ~ Binomial(n, 1/2), two-sided p = min(1, 2 P(X <=
min(b, c))).
"""

import math

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


def wilson(successes, n, z=Z95):
    """Return (low, high) of the Wilson score interval for ``successes`` of ``n``; NaN at n=0."""
    if n <= 0:
        return math.nan, math.nan
    if not 0 <= successes <= n:
        raise ValueError(f'successes {successes} not in [0, {n}]')
    p = successes / n
    z2 = z * z
    denominator = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denominator
    low, high = max(0.0, centre - half), min(1.0, centre + half)
    # exact at the ends: 0 successes cannot have a lower bound above 0, nor n an upper below 1
    return (0.0 if successes == 0 else low), (1.0 if successes == n else high)


def wilson_half_width(n, p, z=Z95):
    """Return the half width of the Wilson interval at the proportion ``p`` with ``n`` trials."""
    low, high = wilson(round(p * n), n, z)
    return 0.5 * (high - low)


def mcnemar_exact(b, c):
    """
    Return the two-sided exact McNemar p-value for ``b`` and ``c`` discordant pairs.

    ``b``: pairs where the first method succeeded and the second failed; ``c``: the other way.
    No discordant pair gives 1.
    """
    if b < 0 or c < 0:
        raise ValueError('discordant counts must be >= 0')
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def quantile(values, q):
    """Return the finite values' ``q``-quantile, linearly interpolated; NaN if there are none."""
    xs = sorted(v for v in values if v is not None and math.isfinite(v))
    if not xs:
        return math.nan
    position = q * (len(xs) - 1)
    lo = int(math.floor(position))
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (position - lo)

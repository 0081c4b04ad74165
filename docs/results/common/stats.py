"""Paired differences over seeds with a 95% Student t interval (the results' analyses)."""

import itertools
import statistics

# Two-sided 97.5% Student t quantiles by degrees of freedom.
T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


def paired(name: str, xs: list[float], ys: list[float], ahead: str = "ahead") -> str:
    """`name: mean ± ci over n seeds (k ahead)` of the differences xs − ys."""
    d = [x - y for x, y in zip(xs, ys)]
    if len(d) < 2:
        return f"{name}: {len(d)} pair(s), no interval"
    m, sd = statistics.mean(d), statistics.stdev(d)
    ci = T975.get(len(d) - 1, 2.0) * sd / len(d) ** 0.5
    return f"{name}: {m:+.2f} ± {ci:.2f} over {len(d)} seeds ({sum(1 for v in d if v > 0)} {ahead})"


def wilcoxon_p(d: list[float]) -> float | None:
    """Exact two-sided Wilcoxon signed-rank p of the differences `d` (zeros dropped, tied
    magnitudes given their mean rank; every sign assignment enumerated, so n <= 20)."""
    d = [v for v in d if v != 0]
    n = len(d)
    if n == 0 or n > 20:
        return None
    order = sorted(range(n), key=lambda i: abs(d[i]))
    ranks = [0.0] * n
    i = 0
    while i < n:
        j = i
        while j + 1 < n and abs(d[order[j + 1]]) == abs(d[order[i]]):
            j += 1
        for k in range(i, j + 1):
            ranks[order[k]] = (i + j) / 2 + 1
        i = j + 1
    w = sum(r for r, v in zip(ranks, d) if v > 0)
    mid = sum(ranks) / 2
    extreme = 0
    for signs in itertools.product([0, 1], repeat=n):
        s = sum(r for r, b in zip(ranks, signs) if b)
        if abs(s - mid) >= abs(w - mid) - 1e-9:
            extreme += 1
    return extreme / 2**n

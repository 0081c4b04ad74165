"""Paired differences over seeds with a 95% Student t interval (the results' analyses)."""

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

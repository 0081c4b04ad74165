#!/usr/bin/env python3
"""MPE plan addenda 2 and 3: each side's champion against random, from the committed raw outputs
(`raw-champions/`: `spac pk RUN:championS random --a-side S --json`, and `random random` for the
random player's own-side return in the same seat).

Usage: analyze_champions.py GAME SEED...   (GAME: push or adv)
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "common"))
from stats import paired  # noqa: E402

RAW = Path(__file__).resolve().parent / "raw-champions"


def pk(name: str) -> dict | None:
    f = RAW / f"pk-ch-{name}.json"
    if not f.exists() or f.stat().st_size == 0:
        return None
    return json.loads(f.read_text())


def main() -> None:
    game, seeds = sys.argv[1], [int(s) for s in sys.argv[2:]]
    print(f"| {game} seed | side | champion | margin vs random | own-side return | random's own-side return | champion − random |")
    print("|---|---|---|---|---|---|---|")
    for side in (0, 1):
        rand = pk(f"{game}-random{side}")
        margins, better, crowned = [], [], 0
        for s in seeds:
            r = pk(f"{game}-{s}-champion{side}")
            if r is None:
                print(f"| {s} | {side} | none | - | - | - | - |")
                continue
            crowned += 1
            own = r["a"]["mean"]
            base = rand["a"]["mean"] if rand else float("nan")
            margins.append(r["margin"])
            better.append(own - base)
            print(
                f"| {s} | {side} | {r['a']['policy'].split(':')[-1]} | {r['margin']:+.2f} ± {r['margin_ci95']:.2f} "
                f"| {own:+.2f} | {base:+.2f} | {own - base:+.2f} |"
            )
        print()
        print(f"- side {side}: a champion in {crowned} of {len(seeds)} runs")
        if margins:
            print("- " + paired(f"side {side} champion's margin vs random", margins, [0.0] * len(margins), "above 0"))
            print("- " + paired(f"side {side} champion's own-side return − random's", better, [0.0] * len(better), "above 0"))
        print()


if __name__ == "__main__":
    main()

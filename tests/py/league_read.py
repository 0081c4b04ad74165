#!/usr/bin/env python3
"""An outside client of the league (issue 16): a Python grpcio client whose stubs are
generated at run time from proto/ reports a batch of results (ReportResults), then reads the
run's standings with their uncertainty and its crosstable, and prints one JSON object:

    {"recorded": N, "duplicates": N, "champion": {...} or null, "ratings": [...],
     "pairs": N, "games": G}

Usage: league_read.py --league HOST:PORT --run RUN_ID --proto-dir proto --out-dir DIR
"""

import argparse
import importlib
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from attacks import generate_stubs  # noqa: E402  (the same stub generation)

import grpc  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--league", required=True)
    p.add_argument("--run", required=True)
    p.add_argument("--proto-dir", required=True)
    p.add_argument("--out-dir", required=True)
    args = p.parse_args()
    generate_stubs(args.proto_dir, args.out_dir)
    pb = importlib.import_module("spac.v1.league_pb2")
    stubs = importlib.import_module("spac.v1.league_pb2_grpc")
    league = stubs.LeagueStub(grpc.insecure_channel(args.league))

    # Ten results, the first sent twice: nine recorded, one duplicate.
    results = [
        pb.ReportResultRequest(
            run_id=args.run,
            worker_id="py-worker",
            report_id=i,
            returns=[1.0, 0.0],
            versions=[1, 2],
            length=20,
        )
        for i in [1] + list(range(1, 10))
    ]
    out = league.ReportResults(pb.ReportResultsRequest(results=results), timeout=10)
    recorded = sum(1 for o in out.outcomes if o.WhichOneof("outcome") == "recorded")
    duplicates = sum(
        1 for o in out.outcomes if o.WhichOneof("outcome") == "recorded" and o.recorded.duplicate
    )

    st = league.Standings(pb.StandingsRequest(run_id=args.run), timeout=10)
    ct = league.Crosstable(pb.CrosstableRequest(run_id=args.run), timeout=10)
    rating = lambda r: {  # noqa: E731
        "version": r.version,
        "rating": r.rating,
        "sd": r.sd,
        "lower": r.lower,
        "games": r.games,
    }
    print(
        json.dumps(
            {
                "recorded": recorded,
                "duplicates": duplicates,
                "champion": (
                    rating(st.fitted_champion) if st.HasField("fitted_champion") else None
                ),
                "challenger": st.challenger,
                "ratings": [rating(r) for r in st.snapshot_ratings],
                "crosstable_snapshots": [s.version for s in ct.snapshots],
                "pairs": len(ct.pairs),
                "games": sum(p.games for p in ct.pairs),
            }
        ),
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

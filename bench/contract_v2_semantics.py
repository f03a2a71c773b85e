"""Check that contract v2 carried every synthetic figure over except those its item 8 changes on purpose.

Runs the synthetic quick demo with the pre-v2 semantics restored in-process: DROP on an empty buffer is forced
to QUERY, and ``never`` queries at frame 0. Every row must then equal the pre-v2 code's results exactly
(bench/results/contract_v2_synthetic_quick.json: 18 of 18 rows identical at commit 5fbb524; the per-scene random
streams that came after move the random and learned rows, so later commits no longer match). Serial executor, so the patch
reaches every episode. About 10 minutes on one core.

    .venv/bin/python bench/contract_v2_semantics.py --out runs/v2_old_item8
"""

import argparse

from asscg.cli import main
from asscg.core import actions, policies
from asscg.core.protocols import Decision

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/v2_old_item8")
    args = parser.parse_args()
    actions.QCD_SPACE.on_empty[int(actions.QCD.DROP)] = int(actions.QCD.QUERY)
    policies.NeverQuery.act = lambda self, inp: Decision(int(actions.QCD.QUERY if inp.frame == 0 else actions.QCD.DROP))
    main(["demo", "--benchmark", "synthetic", "--out", args.out, "executor=serial"])

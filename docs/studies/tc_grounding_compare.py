"""The grounding study's paired comparisons (docs/protocol.md, "Teaching the binding"), from the
episode tables kept in docs/studies/tc_grounding/ (as tc_compare.py does for the lever study).

    python docs/studies/tc_grounding_compare.py
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import pandas as pd  # noqa: E402
from tc_compare import compare  # noqa: E402

TABLES = Path(__file__).parent / "tc_grounding"
PAIRS = [  # (arm, reference), E = 8 and E = 2 each against the same re-planning
    ("grounded_e8", "base_e8"), ("grounded_e2", "base_e2"), ("base_e2", "base_e8"),
    ("grounded_e2", "grounded_e8"),
    ("pointing_e8", "base_e8"), ("pointing_e2", "base_e2"), ("grounded240_e8", "grounded_e8"),
    ("grounded240_e2", "grounded_e2"), ("grounded_s1_e8", "base_s1_e8"), ("grounded_s1_e2", "base_s1_e2"),
    # both training seeds pooled: 100 pairs
    ("grounded_e8+grounded_s1_e8", "base_e8+base_s1_e8"),
    ("grounded_e2+grounded_s1_e2", "base_e2+base_s1_e2"),
    ("pointing_s1_e8", "base_s1_e8"), ("pointing_s1_e2", "base_s1_e2"),
    ("pointing_e8+pointing_s1_e8", "base_e8+base_s1_e8"),
    ("pointing_e2+pointing_s1_e2", "base_e2+base_s1_e2"),
    # on rendered layouts (docs/studies/tc_layouts.sh): the backbone started from one taught on 8000 layouts
    # (layoutinit), or co-trained on them throughout (cotrain), each against grounding of the same seed
    ("layoutinit_e8", "grounded_e8"), ("layoutinit_e2", "grounded_e2"),
    ("layoutinit_s1_e8", "grounded_s1_e8"), ("layoutinit_s1_e2", "grounded_s1_e2"),
    ("layoutinit_e8+layoutinit_s1_e8", "grounded_e8+grounded_s1_e8"),
    ("layoutinit_e2+layoutinit_s1_e2", "grounded_e2+grounded_s1_e2"),
    ("cotrain_e8", "grounded_e8"), ("cotrain_e2", "grounded_e2"),
    ("cotrain_s1_e8", "grounded_s1_e8"), ("cotrain_s1_e2", "grounded_s1_e2"),
    ("cotrain_e8+cotrain_s1_e8", "grounded_e8+grounded_s1_e8"),
    ("cotrain_e2+cotrain_s1_e2", "grounded_e2+grounded_s1_e2"),
    ("cotrain_e2+cotrain_s1_e2", "base_e2+base_s1_e2"),
    ("cotrain_e2+cotrain_s1_e2", "cotrain_e8+cotrain_s1_e8"),
    # co-trained on the first 1000 of the 8000 layouts, against 8000
    ("cotrain1k_e8+cotrain1k_s1_e8", "cotrain_e8+cotrain_s1_e8"),
    ("cotrain1k_e2+cotrain1k_s1_e2", "cotrain_e2+cotrain_s1_e2"),
    ("cotrain1k_e2+cotrain1k_s1_e2", "grounded_e2+grounded_s1_e2"),
    # the co-trained seed-0 policy fully fine-tuned (6000 steps, no layouts) against itself before
    ("ft_cotrain_e2", "cotrain_e2"),
    # the protocol's two stages on T.C. alone (pretraining split, then the 60-demo store): co-trained vs pi0
    ("twostage_cotrain_e8", "twostage_base_e8"), ("twostage_cotrain_e2", "twostage_base_e2"),
]  # fmt: skip

if __name__ == "__main__":
    for name in ("expert", "replay"):
        ref = pd.read_parquet(TABLES / f"ref_{name}.parquet")
        print(f"reference {name}: {int(ref['success'].sum())}/{len(ref)}")
    present = [
        (a, r)
        for a, r in PAIRS
        if all((TABLES / f"eval_{n}.parquet").exists() for n in f"{a}+{r}".split("+"))
    ]
    compare(present, TABLES)

"""The Table-Cleaning study's paired comparisons (docs/protocol.md, "Table-Cleaning: what the
policy lacks"), from the episode tables kept in docs/studies/tc_levers/.

    python docs/studies/tc_compare.py

Per arm: successes of 50 and mean progress; against its reference arm, b and c (exact McNemar),
the success difference with its 95% episode-bootstrap interval (trial states resampled; pooled
seeds as strata) and the exact 80%-power MDE at the observed discordance, and the progress
difference with a sign-flip test (100k flips, seed 0).
"""

from pathlib import Path

import numpy as np
import pandas as pd

from pamae.reporting.metrics import mcnemar_exact, minimum_detectable_difference, stratified_bootstrap

TABLES = Path(__file__).parent / "tc_levers"
PAIRS = [  # (arm, reference)
    ("grid5", "base"), ("priv", "base"), ("demos240", "base"), ("base_e4", "base"), ("base_e2", "base"),
    ("priv_e4", "priv"), ("priv_e2", "priv"), ("steps18k_e8", "base"), ("steps18k_e2", "base_e2"),
    ("demos240_18k_e8", "base"), ("demos240_18k_e2", "base_e2"),
]  # fmt: skip


def table(name: str, tables: Path = TABLES) -> pd.DataFrame:
    """An arm's episodes by trial; "a+b" pools arms (e.g. two training seeds) as (part, trial) pairs."""
    parts = [
        pd.read_parquet(tables / f"eval_{n}.parquet").set_index("trial").sort_index() for n in name.split("+")
    ]
    return pd.concat(parts, keys=range(len(parts)))


def compare(pairs: list[tuple[str, str]], tables: Path = TABLES) -> None:
    """Print each arm's paired comparison with its reference arm (rng seed 0 for the flips)."""
    rng = np.random.default_rng(0)
    for arm, reference in pairs:
        a, r = table(arm, tables), table(reference, tables)
        b = int((a["success"] & ~r["success"]).sum())
        c = int((~a["success"] & r["success"]).sum())
        d = (a["progress"] - r["progress"]).to_numpy()
        flips = rng.choice([-1, 1], size=(100_000, len(d)))
        p = float((np.abs((flips * d).mean(1)) >= abs(d.mean()) - 1e-12).mean())
        paired = (a["success"].astype(int) - r["success"].astype(int)).to_numpy()
        parts = a.index.get_level_values(0)  # pooled arms: each part (training seed) a stratum
        ci = stratified_bootstrap(paired, ["tc"] * len(paired), parts, seed=0)
        mde = minimum_detectable_difference(len(paired), (b + c) / len(paired))
        print(
            f"{arm} vs {reference}: {int(a['success'].sum())}/{len(a)}, progress {a['progress'].mean():.3f}; "
            f"b = {b}, c = {c}, McNemar p = {mcnemar_exact(b, c):.3g}; success {100 * ci.estimate:+.1f} "
            f"[{100 * ci.low:+.1f}, {100 * ci.high:+.1f}] points (95% episode bootstrap), MDE at this "
            f"discordance {100 * mde:.1f}; progress {d.mean():+.3f} (p = {p:.3f})"
        )


def main() -> None:
    for name in ("expert", "replay"):
        ref = pd.read_parquet(TABLES / f"ref_{name}.parquet")
        print(f"reference {name}: {int(ref['success'].sum())}/{len(ref)}")
    compare(PAIRS)
    for share in (0.2, 0.3):
        mde = 100 * minimum_detectable_difference(50, share)
        print(f"MDE at 50 pairs, discordant share {share}: {mde:.1f} points")


if __name__ == "__main__":
    main()

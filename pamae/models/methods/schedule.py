"""The two-stage schedule of the auxiliary loss weights (paper Sec. III-C), shared by the
kinds that use it (pamae, labeled):

    Stage 1 (first stage1_fraction of the steps):  the kind's Stage-1 weights (PAMAE: lambda_b1 L_lb)
    Stage 2 (the rest):  the kind's full weights; over the last anneal_fraction (30%) of Stage 2
    the annealed ones (l_phase, l_route, l_lb) fall linearly to anneal_to (10%) of their values.

-S1 is stage1_fraction = 0 (Stage 2 from step 0, same total steps).
"""

from __future__ import annotations


def anneal_factor(step: int, stage2_start: int, total: int, fraction: float, floor: float) -> float:
    """1 until the last `fraction` of Stage 2, then linear down to `floor` at the final step."""
    anneal_start = stage2_start + (1.0 - fraction) * (total - stage2_start)
    if step <= anneal_start or total <= anneal_start:
        return 1.0
    progress = min((step - anneal_start) / (total - anneal_start), 1.0)
    return 1.0 + (floor - 1.0) * progress


def stage2_factor(
    step: int, total: int, stage1_fraction: float, anneal_fraction: float, anneal_to: float
) -> float | None:
    """None during Stage 1; in Stage 2 the factor of the annealed weights at `step` of `total`."""
    stage2_start = round(stage1_fraction * total)
    if step < stage2_start:
        return None
    return anneal_factor(step, stage2_start, total, anneal_fraction, anneal_to)

"""Loss weights over fine-tuning steps: PAMAE's two-stage schedule (paper Sec. III-C).

    Stage 1 (first stage1_fraction of the steps):  L = L_fm + lambda_b1 L_lb
    Stage 2 (the rest):  L = L_fm + l_phase L_phase + l_route L_route + l_smooth L_smooth + l_lb L_lb
    over the last anneal_fraction (30%) of Stage 2, l_phase, l_route and l_lb fall linearly to
    anneal_to (10%) of their values; L_fm and L_smooth keep theirs.

-S1 is stage1_fraction = 0 (Stage 2 from step 0, same total steps). pi0 (labeled) uses the
same schedule with only l_phase non-zero. Dense and progress methods have constant weights.
"""

from __future__ import annotations

from pamae.models.config import MethodConfig


def anneal_factor(step: int, stage2_start: int, total: int, fraction: float, floor: float) -> float:
    """1 until the last `fraction` of Stage 2, then linear down to `floor` at the final step."""
    anneal_start = stage2_start + (1.0 - fraction) * (total - stage2_start)
    if step <= anneal_start or total <= anneal_start:
        return 1.0
    progress = min((step - anneal_start) / (total - anneal_start), 1.0)
    return 1.0 + (floor - 1.0) * progress


def loss_weights(method: MethodConfig, step: int, total: int) -> dict[str, float]:
    """lambda for each auxiliary term at `step` (0-based) of `total` fine-tuning steps."""
    if method.kind == "progress":
        return {"progress": method.lambda_progress, "forward": method.lambda_forward}
    if method.kind == "dense":
        return {}
    stage2_start = round(method.stage1_fraction * total)
    if step < stage2_start:
        return {"phase": 0.0, "route": 0.0, "smooth": 0.0, "lb": method.lambda_b1}
    factor = anneal_factor(step, stage2_start, total, method.anneal_fraction, method.anneal_to)
    return {
        "phase": method.lambda_phase * factor,
        "route": method.lambda_route * factor,
        "smooth": method.lambda_smooth,
        "lb": method.lambda_lb * factor,
    }

"""The diagnostic studies are workflow rules (workflow/rules/diagnostics.smk): their jobs run the
workflow's own training and evaluation command lines, the privileged ones with the object state,
and `all` runs none of them (a dry run of the smoke DAG)."""

from __future__ import annotations

import re

from _workflow_dry_run import dry_run, shells


def test_the_studies_run_the_workflows_command_lines(tmp_path):
    out = dry_run(tmp_path, "privileged", "pi05_study")
    counts = dict(re.findall(r"^(\w+)\s+(\d+)$", out, re.M))
    assert counts["env_state"] == "10"  # both splits x 5 tasks
    assert counts["pretrain_privileged"] == "1" and counts["finetune_diagnostic"] == "2"
    assert counts["pi05_pretrain"] == counts["pi05_finetune"] == "5" and counts["pi05_evaluate"] == "25"
    train = shells(out, "pamae train ")
    privileged = [
        s for s in train if "--method pi0_privileged " in s or "--method pamae_pi0_privileged " in s
    ]
    assert len(privileged) == 3 and all("--env-state results/smoke/env_state/" in s for s in privileged)
    # every backbone has the recipe's grounding head: each training reads its split's targets and layouts
    for shell in train:
        split = "pretrain_demos" if "--stage pretrain" in shell else "demos"
        assert f"--env-state results/smoke/env_state/{split}/" in shell
        assert f"--layouts results/smoke/layouts/{split}/" in shell
    study = [s for s in train if "diagnostics/pi05_steps" in s]
    assert len(study) == 10
    assert all("--config results/smoke/diagnostics/pi05_steps6000/config.yaml" in s for s in study)
    evals = shells(out, "pamae eval ")
    assert any("--method pamae_pi0_privileged " in s for s in evals)
    assert sum("diagnostics/pi05_steps6000/methods/pi05_fused_time/" in s for s in evals) == 5


def test_all_runs_no_study(tmp_path):
    out = dry_run(tmp_path, "all")
    assert not re.search(r"^(pretrain_privileged|finetune_diagnostic|pi05_\w+)\s+\d+$", out, re.M)
    assert "privileged" not in "\n".join(shells(out, "pamae "))


def test_without_the_grounding_head_training_reads_no_env_state(tmp_path):
    """model_common.grounding_weight 0: the protocol's trainings read the stores and labels only."""
    out = dry_run(tmp_path, "all", override="model_common: {grounding_weight: 0.0}\n")
    counts = dict(re.findall(r"^(\w+)\s+(\d+)$", out, re.M))
    assert "env_state" not in counts and "layouts" not in counts
    assert not any("--env-state" in s or "--layouts" in s for s in shells(out, "pamae train "))

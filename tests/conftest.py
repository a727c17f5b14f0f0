"""Shared fixtures, and the two test tiers.

`make test` runs `pytest -m "not slow and not e2e"`, the fast tier for between two edits;
`make check` runs every test (docs/design.md §13). The markers are given here, by file or by
test, rather than in the test files, so that the tiers are read and changed in one place. A
test named in neither list is in the fast tier, so a new test is fast unless it is put here
(or marked `@pytest.mark.slow` in its file). The lists come from per-test durations of the
whole suite (docs/measurements.md, "The test tiers"): a test is slow when its own time, or the
module fixture it needs, runs to tens of seconds. `tests/test_tiers.py` checks that every name
here still exists.
"""

from __future__ import annotations

import pytest
from _policy_data import make_stores

# the smoke-scale workflow end to end, through Snakemake
E2E_FILES = frozenset({"test_workflow.py"})

# every test of these files is slow
SLOW_FILES = frozenset({"test_ddp.py"})  # torchrun with two gloo processes

# single slow tests, as "file::test" (a class's tests as "file::Class::test"; parameters left off):
# each took 8 s or more under load with its fixtures (about 4 s on an idle machine), or shares a
# module fixture that only slow tests use (test_video's evaluated trial)
SLOW_TESTS = frozenset(
    {
        "test_bench_train.py::test_bench_train_prints_rates_and_breakdown",
        "test_benchmarks.py::test_bench_data_prints_collect_and_render_rates",
        "test_benchmarks.py::test_bench_env_prints_both_control_paths_and_the_floor",
        "test_benchmarks.py::test_bench_eval_runs_a_job_both_ways_with_the_same_episodes",
        "test_benchmarks.py::test_bench_models_prints_latency_and_throughput_of_every_method_kind",
        "test_benchmarks.py::test_closed_loop_vs_demo_starts_on_the_demo_and_prints_every_step",
        "test_benchmarks.py::test_diagnostics_compare_pairs_the_runs_it_finds",
        "test_benchmarks.py::test_diagnostics_normalization_measures_the_half_range_in_stds",
        "test_benchmarks.py::test_replay_demos_solves_the_demos_own_start_state",
        "test_benchmarks.py::test_subgoals_counts_every_trial_once",
        "test_code_inputs.py::test_closure_covers_every_pamae_module_an_import_loads",
        "test_code_inputs.py::test_every_job_declares_the_closure_of_the_module_its_command_runs",
        "test_collect_render.py::test_env_state_cli_records_what_the_env_reads_at_each_frame",
        "test_collect_render.py::test_render_fills_both_cameras_at_the_requested_size",
        "test_collect_render.py::test_render_is_deterministic",
        "test_config.py::test_every_step_takes_config_and_scale",
        "test_config.py::test_the_config_module_loads_jsonschema_without_the_slow_iri_checker",
        "test_cross_checks.py::test_eval_refuses_a_checkpoint_named_as_another_method_and_an_existing_out",
        "test_diagnostic_rules.py::test_all_runs_no_study",
        "test_diagnostic_rules.py::test_the_studies_run_the_workflows_command_lines",
        "test_diagnostics.py::test_privileged_pretrain_finetune_and_inference",
        "test_eval.py::test_action_noise_moves_only_the_arm_and_repeats",
        "test_eval.py::test_batched_trials_equal_trials_run_one_at_a_time",
        "test_eval.py::test_eval_reads_its_settings_from_the_config_and_a_flag_overrides_one",
        "test_eval.py::test_evaluation_sees_robosuites_images_at_any_batch_size",
        "test_eval.py::test_expert_policy_succeeds_through_the_eval_loop",
        "test_flow.py::test_learned_velocity_covers_both_modes",
        "test_full_finetune.py::test_dart_collection_records_its_noise",
        "test_full_finetune.py::test_a_dart_demo_replays_from_its_executed_actions",
        "test_full_finetune.py::test_dart_episodes_are_seeded_and_leave_the_plain_trajectory",
        "test_full_finetune.py::test_every_method_kind_fine_tunes_its_backbone",
        "test_full_finetune.py::test_weight_average_is_deterministic_and_resumable",
        "test_integrity.py::test_a_step_started_by_snakemake_stops_when_snakemake_is_killed",
        "test_references.py::test_the_smoke_dag_runs_every_reference_before_the_report",
        "test_references.py::test_the_expert_solves_its_own_trial_states_at_low_randomization",
        "test_render_path.py::test_a_borrowed_renderer_draws_what_an_own_renderer_draws",
        "test_render_path.py::test_the_shared_renderer_has_its_own_context_when_mujoco_was_imported_first",
        "test_lean_control.py::test_a_controller_it_does_not_cover_runs_robosuites_path",
        "test_lean_control.py::test_expert_rollout_is_bitwise_robosuites",
        "test_report.py::test_averages_carry_an_episode_bootstrap_interval",
        "test_report.py::test_claims_are_deterministic_and_ignore_row_order",
        "test_report.py::test_comparison_names_no_seed_interval_and_states_the_power",
        "test_report.py::test_routing_table_with_the_two_reference_routers",
        "test_report.py::test_success_cells_carry_wilson_intervals",
        "test_report.py::test_table2_has_tasks_as_rows_and_ablations_as_columns",
        "test_report.py::test_the_tables_rows_and_columns_come_from_the_config",
        "test_robosuite_conventions.py::test_camera_sizes_give_images_of_that_size",
        "test_robosuite_conventions.py::test_reward_sparse_scaled_and_shaped_over_an_expert_demo",
        "test_robosuite_conventions.py::test_robosuite_make_with_its_standard_arguments_and_a_gym_wrapper",
        "test_task_drawer_cycle.py::test_expert_succeeds",
        "test_task_lid_open.py::test_expert_solves_with_grasp_and_transport",
        "test_task_registry.py::test_an_episode_is_a_pure_function_of_its_seed",
        "test_task_registry.py::test_randomization_factor_shrinks_the_continuous_ranges",
        "test_train.py::test_a_work_dir_run_resumes_after_a_kill_and_only_then_fills_out",
        "test_train.py::test_frozen_backbone_finetune_of_each_method_reads_the_pretrain_cache",
        "test_train.py::test_resume_reaches_the_uninterrupted_weights",
        "test_validation.py::test_expert_specialization_benchmark_runs_at_a_tiny_size",
        "test_validation.py::test_validation_pairs_benchmark_runs_at_a_tiny_size",
        "test_video.py::test_errors_name_the_trial_seed_and_the_checkpoint",
        "test_video.py::test_pick_never_claims_a_success_the_replay_did_not_show",
        "test_video.py::test_video_of_a_trial_replays_it_and_reads_back",
    }
)


def tier_key(item: pytest.Item) -> str:
    """The node `tests/test_x.py::test_y[param]` as `test_x.py::test_y`, the lists' form."""
    return f"{item.path.name}::{item.nodeid.split('::', 1)[1].split('[', 1)[0]}"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.name in E2E_FILES:
            item.add_marker(pytest.mark.e2e)
        if item.path.name in SLOW_FILES or tier_key(item) in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """Two tiny synthetic demo stores (16 px) and their phase labels: (demos, labels)."""
    return make_stores(tmp_path_factory.mktemp("stores"), count=2, image_size=16)

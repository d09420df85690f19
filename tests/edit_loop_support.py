"""The tests the edit loop (`make test-fast`) leaves out for the CPU they cost: one table, applied at collection.

A test named in `OUT_OF_THE_EDIT_LOOP` gets the `slow` marker, so `make test` and CI still run it and
`make test-fast` does not; one that uses the database gets `postgres` too, so `make test-postgres` (the quick
database tests and the slow ones marked `postgres`) still runs it on PostgreSQL as it did while it was quick.
Kept in one table rather than as decorators at each test so that what the fast loop no longer covers reads in one
place, with what each test cost. A name that no longer exists in its file fails the collection of that file
(the table must not silently go stale).
"""

from __future__ import annotations

import pytest

#: "file::test" (a parametrized test's name without its [case] covers every case) → the CPU seconds it took in
#: the edit loop when it was moved out (`--cpu-durations`, summed over its cases; the edit loop run in two halves
#: at a load of 6–10 on 2 cores, then again for the last 24 entries). A shared fixture's build is charged to its
#: first user, so a figure can include one.
OUT_OF_THE_EDIT_LOOP: dict[str, float] = {
    "tests/test_active_job.py::test_every_change_of_a_session_with_a_running_job_is_refused_alike": 0.8,
    "tests/test_app_shared.py::test_apps_sharing_routes_each_answer_from_their_own_database": 0.8,
    "tests/test_averaging.py::test_averaging_reduces_corner_scatter_as_one_over_root_n": 1.1,
    "tests/test_averaging.py::test_study_with_a_tracker_registers_each_level": 0.8,
    "tests/test_calibration.py::test_sigmas_equal_opencvs_dense_covariance_on_real_corners": 0.8,
    "tests/test_cli_calibrate.py::test_board_size_matching_no_image_fails": 1.9,
    "tests/test_cli_calibrate.py::test_correspondences_get_the_canonical_order_of_the_detector": 0.9,
    "tests/test_cli_calibrate.py::test_correspondences_of_a_colour_ordered_board_without_images_are_refused": 0.5,
    "tests/test_cli_calibrate.py::test_rational_model_on_ordinary_data_warns_that_it_is_degenerate": 0.6,
    "tests/test_cli_calibrate.py::test_resampled_sigma_on_real_images_and_resample_off": 0.7,
    "tests/test_cli_predict_register.py::test_predict_simple_table_given_f_and_lstsq": 0.7,
    "tests/test_cli_sessions.py::test_simulate_says_why_a_linear_session_is_degenerate": 1.7,
    "tests/test_cli_startup.py::test_help_and_version_load_no_web_database_or_rerun": 1.6,
    "tests/test_delta_y_model.py::test_true_rail_delta_y_zero_and_choice_over_the_line": 4.1,
    "tests/test_detection.py::test_bytes_decode_and_bad_input_are_data": 1.0,
    "tests/test_detection.py::test_colour_rule_labels_the_physical_corners_at_any_inplane_angle": 0.7,
    "tests/test_detection.py::test_float32_average_refines_better_than_one_frame": 0.7,
    "tests/test_detection.py::test_second_classic_pass_finds_what_the_halved_copy_misses_without_sb": 0.8,
    "tests/test_detection_probe.py::test_on_real_views_the_lattice_is_the_board_and_never_a_cut": 1.1,
    "tests/test_detection_real.py::test_a_blurred_whole_board_at_1280_passes_both_probes_and_is_found_by_sb": 1.1,
    "tests/test_detection_real.py::test_board_declared_one_short_is_named_with_its_likely_size": 0.9,
    "tests/test_detection_sets.py::test_a_margin_less_distorted_board_near_the_border_is_found": 1.3,
    "tests/test_filters.py::test_a_spatial_filter_bias_on_corners_is_measured_and_reported": 1.3,
    "tests/test_filters.py::test_simulator_spikes_name_the_median_as_the_true_best_filter": 2.4,
    "tests/test_filters.py::test_the_study_gives_the_figures_it_gave_before_its_split": 1.4,
    "tests/test_filters.py::test_with_spikes_the_median_beats_the_mean_at_equal_n": 1.4,
    "tests/test_filters.py::test_without_spikes_the_mean_is_no_worse_than_the_median_within_noise": 1.3,
    "tests/test_format_registry.py::test_a_new_format_is_one_registry_entry_api_cli_and_manifest": 0.8,
    "tests/test_formats.py::test_mrcal_reads_what_vantage_wrote_and_projects_like_opencv": 1.3,
    "tests/test_formats.py::test_vantage_reads_a_model_mrcal_wrote": 0.9,
    "tests/test_foundation.py::test_upgrade_downgrade_upgrade_and_check": 1.0,
    "tests/test_gc.py::test_frames_replaced_by_an_extension_are_collected": 0.6,
    "tests/test_handeye.py::test_failing_solvers_are_reported_never_nan": 1.4,
    "tests/test_handeye.py::test_robot_based_error_matches_the_injected_noise": 2.3,
    "tests/test_handeye.py::test_rotation_diversity_warning_on_the_linear_translation_only_path": 1.4,
    "tests/test_handeye_mounts.py::test_the_wrong_mount_does_not_fit": 1.9,
    "tests/test_handeye_pages.py::test_every_page_answers_for_a_degenerate_robot_motion": 2.1,
    "tests/test_handeye_pose_files.py::test_a_bad_pose_file_fails_the_extension_and_stores_nothing": 0.7,
    "tests/test_handeye_pose_files.py::test_an_extension_reads_a_pose_file_as_the_import_does": 1.3,
    "tests/test_hardening.py::test_state_changing_requests_without_a_token_follow_the_same_origin_rule": 1.2,
    "tests/test_hardening.py::test_the_autoincrement_migration_keeps_every_row": 1.1,
    "tests/test_hardening3.py::test_a_5001_digit_integer_in_session_json_is_a_422": 1.7,
    "tests/test_hardening3.py::test_import_dir_prints_one_line_for_a_5001_digit_session_json": 2.2,
    "tests/test_hardening3.py::test_without_a_token_only_own_hosts_are_answered": 0.7,
    "tests/test_import_folder.py::test_a_bad_folder_fails_in_the_request_and_leaves_nothing": 2.1,
    "tests/test_import_folder.py::test_a_folder_extends_a_stored_session_in_place": 1.2,
    "tests/test_import_memory.py::test_an_import_without_a_robot_loads_no_scipy": 6.9,
    "tests/test_import_memory.py::test_the_processes_that_import_load_no_scipy": 6.2,
    "tests/test_import_persist.py::test_storing_an_import_selects_no_row_of_a_new_location": 2.8,
    "tests/test_job_stages.py::test_the_import_jobs_answer_lists_its_stages_in_order": 3.3,
    "tests/test_joint_adjustment.py::test_the_eye_in_hand_solution_is_the_optimum_of_an_independent_solve": 0.6,
    "tests/test_joint_errors.py::test_the_overall_error_is_the_papers_formula_and_its_interval_holds_the_truth": 0.7,
    "tests/test_joint_stage_units.py::test_a_resolve_rescales_stored_poses_as_the_import_did_and_adjusts_them_jointly":
        1.1,
    "tests/test_joint_stage_units.py::test_poses_rescaled_from_metres_give_the_joint_numbers_of_the_same_poses_in_mm":
        1.4,
    "tests/test_joint_tracker.py::test_an_smr_off_the_board_centre_is_found_where_the_sequential_registration_assumes_the_centre":
        0.7,
    "tests/test_joint_tracker.py::test_pick_and_place_determines_tracker_from_base_and_the_smr_point": 2.1,
    "tests/test_joint_tracker.py::test_the_straight_line_path_leaves_the_tracker_out_with_a_warning": 0.5,
    "tests/test_layering.py::test_layer_imports_only_downward": 2.0,
    "tests/test_layering.py::test_no_import_cycles_between_modules": 2.5,
    "tests/test_layering.py::test_only_store_results_writes_the_result_rows": 0.6,
    "tests/test_migration_delta_y_keys.py::test_the_migration_renames_the_column_and_the_keys_both_ways": 0.8,
    "tests/test_openapi_fuzz.py::test_api_conforms_to_its_schema": 12.0,  # every operation, on the idle machine
    "tests/test_parallel_calibration.py::test_apply_mode_on_two_threads_equals_one_thread_to_the_bit": 2.8,
    "tests/test_parallel_calibration.py::test_replicates_split_over_threads_equal_one_batch_to_the_bit": 2.7,
    "tests/test_parallel_calibration.py::test_the_k1k2_solve_started_ahead_gives_the_same_calibration": 1.0,
    "tests/test_placements.py::test_board_counts_stay_exact_through_imports_additions_deletes_reimports_and_edits": 0.7,
    "tests/test_placements.py::test_every_sort_key_orders_every_row_with_nulls_last": 1.2,
    "tests/test_placements.py::test_filters_return_exactly_the_matching_rows": 1.3,
    "tests/test_placements_driver.py::test_every_page_is_the_bytes_of_the_validated_model": 0.9,
    "tests/test_plan_api.py::test_plan_a_stored_session": 5.0,
    "tests/test_plan_session.py::test_exact_measurements_give_the_scenarios_own_plan": 1.3,
    "tests/test_planner.py::test_rail_delta_y_equals_ground_truth": 1.3,
    "tests/test_queue_workers.py::test_in_process_jobs_name_their_worker": 4.3,
    "tests/test_queue_workers.py::test_the_queue_needs_postgresql": 1.5,
    "tests/test_registration.py::test_residual_sum_of_squares_has_3n_minus_6_degrees_of_freedom": 0.7,
    "tests/test_registration.py::test_why_the_threshold_is_0_01": 1.0,
    "tests/test_report_schema.py::test_delta_y_is_spelled_one_way_in_the_api": 1.1,
    "tests/test_report_stored.py::test_a_stored_document_with_an_unknown_key_still_gives_the_report": 3.5,
    "tests/test_session_page_details.py::test_patch_refuses_bad_names_and_notes_and_changes_nothing": 1.2,
    "tests/test_simulate.py::test_balanced_position_lies_inside_the_default_rail": 1.6,
    "tests/test_simulate.py::test_calibration_recovers_the_intrinsics_at_every_default_location": 2.4,
    "tests/test_simulate.py::test_ground_truth_states_the_burst_model": 1.7,
    "tests/test_simulate.py::test_rendered_corners_match_the_true_projection": 2.5,
    "tests/test_simulate.py::test_scenario_file_round_trips_and_cli_runs": 1.0,
    "tests/test_simulate.py::test_session_folder_follows_the_import_layout": 1.5,
    "tests/test_simulate.py::test_tracker_csv_is_the_true_smr_plus_noise": 1.2,
    "tests/test_skew.py::test_skew_calibration_equals_an_independent_levenberg_marquardt": 1.2,
    "tests/test_skew.py::test_without_skew_flag_gamma_stays_zero": 0.8,
    "tests/test_targets_charuco.py::test_a_cut_charuco_burst_feeds_both_studies_by_corner_id": 1.2,
    "tests/test_targets_charuco.py::test_markers_of_another_dictionary_are_named": 0.8,
    "tests/test_targets_charuco.py::test_refined_corners_meet_the_truth_where_opencvs_drift": 1.0,
    "tests/test_uncertainty.py::test_shared_intrinsics_beat_per_location_ones_on_the_default_scene": 1.2,
    "tests/test_uncertainty.py::test_sigma_delta_y_with_the_views_reposed_together_equals_refine_pose_to_3_digits": 1.1,
    "tests/test_uncertainty.py::test_the_jackknife_of_the_demos_joint_model_equals_cold_re_solves_to_3_digits": 3.6,
    "tests/test_uncertainty.py::test_warm_started_jackknife_equals_cold_re_solves_to_3_digits": 2.6,
    "tests/test_viewer.py::test_recording_route_and_viewer_files": 1.6,
    "tests/test_web_delivery.py::test_etags_give_304_and_change_with_the_content": 1.1,
}


def _base_id(nodeid: str) -> str:
    """`file::test` of a node id: the [case] of a parametrized test dropped."""
    return nodeid.split("[", 1)[0]


def move_out_of_the_edit_loop(items: list[pytest.Item]) -> None:
    """Mark `slow` (and `postgres` where the test uses the database: call after the `db` markers are set) every
    collected test named in `OUT_OF_THE_EDIT_LOOP`; fail naming the entry when a collected file lacks a test the
    table names for it."""
    files: dict[str, pytest.Item] = {}
    for item in items:
        files.setdefault(item.nodeid.split("::", 1)[0], item)
        if _base_id(item.nodeid) not in OUT_OF_THE_EDIT_LOOP:
            continue
        item.add_marker(pytest.mark.slow)
        if item.get_closest_marker("db") is not None:
            item.add_marker(pytest.mark.postgres)
    for entry in OUT_OF_THE_EDIT_LOOP:
        path, _, name = entry.partition("::")
        item = files.get(path)
        module = getattr(item, "module", None)
        if module is not None and not hasattr(module, name.split("::")[0]):
            raise pytest.UsageError(f"tests/edit_loop_support.py names {entry!r}, but {path} has no test "
                                    f"{name.split('::')[0]!r}: rename or remove the entry")

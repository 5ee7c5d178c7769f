"""Where each testable statement of ref §10 (`docs/adis16350_reference.md`) is tested.

Every statement 1–40 applies and has at least one test; none is left out as not applicable. Notes on
scope, kept here so they are not lost:
* 1: the spidev half runs against a stand-in for the `spidev` module, since the real one needs a Linux
  SPI device this machine does not have; the stand-in records what the backend sets on it.
* 37–39: "the kernel" is a re-statement in test_adis_codec.py of the adis16400 driver's decode from
  ref §6 (no Linux IIO device here), so they check the same arithmetic, not a running kernel.
* 27, 40 include design choices the reference marks as such (1 offset LSB; unused bits read as 0).
The mapping below is checked: each statement must be listed and each named test must exist.
"""

from __future__ import annotations

import importlib

import pytest

P, C, S, F = "test_adis_protocol", "test_adis_codec", "test_adis_sim", "test_adis_faults"

STATEMENT_TESTS: dict[int, list[tuple[str, str]]] = {
    1: [(P, "test_driver_configures_mode_3_and_whole_frames"),
        (P, "test_spidev_backend_mode_3_msb_first_two_bytes_per_frame")],
    2: [(P, "test_clock_limit_follows_smpl_prd_and_drops_right_after_a_write_entering_normal_mode"),
        (P, "test_the_simulator_flags_a_host_that_is_too_fast")],
    3: [(P, "test_stall_and_frame_spacing_meet_both_minimums")],
    4: [(P, "test_command_words"), (P, "test_read_low_byte_is_dont_care_in_the_simulator")],
    5: [(P, "test_command_words")],
    6: [(P, "test_answer_comes_in_the_next_frame_and_k_registers_take_k_plus_1_frames")],
    7: [(P, "test_answer_comes_in_the_next_frame_and_k_registers_take_k_plus_1_frames")],
    8: [(P, "test_both_byte_addresses_return_the_whole_register")],
    9: [(P, "test_sixteen_bit_write_is_two_byte_frames_sens_avg_upper_first"),
        (P, "test_sens_avg_writes_never_pass_through_a_forbidden_pair")],
    10: [(P, "test_one_byte_write_leaves_the_other_byte")],
    11: [(P, "test_frames_that_are_not_16_clocks_do_nothing")],
    12: [(P, "test_no_burst_read")],
    13: [(C, "test_nd_and_ea_are_reported_apart_from_the_value")],
    14: [(C, "test_bits_outside_the_field_never_change_the_value")],
    15: [(C, "test_gyro_scale_follows_the_range"), (P, "test_driver_reads_sens_avg_at_start_and_after_each_change")],
    16: [(C, "test_scales_of_accel_supply_temperature_aux")],
    17: [(C, "test_every_word_decodes_as_the_tables_say"), (C, "test_data_sheet_coding_examples"),
         (C, "test_full_scale_and_sign_boundaries")],
    18: [(P, "test_second_poll_in_one_period_has_nd_clear_and_same_data"),
         (F, "test_stale_read_is_no_new_data_and_sets_no_flag")],
    19: [(F, "test_ea_reads_status_and_names_each_bit"), (C, "test_status_names_follow_the_data_sheet_not_the_kernel")],
    20: [(S, "test_status_latches_clears_on_read_and_reasserts_persisting_conditions"),
         (S, "test_supply_and_over_range_bits_clear_by_themselves")],
    21: [(S, "test_supply_and_over_range_bits_clear_by_themselves"), (S, "test_supply_out_tracks_the_supply")],
    22: [(C, "test_offset_widths_and_the_data_sheet_example"),
         (S, "test_zgyro_offset_lowers_the_output_by_the_data_sheet_amount")],
    23: [(P, "test_defaults_after_reset")],
    24: [(P, "test_nv_registers_survive_reset_only_after_a_flash_update")],
    25: [(P, "test_flash_update_duration_and_endurance")],
    26: [(P, "test_factory_restore_zeroes_offsets_and_flushes_the_filter")],
    27: [(S, "test_precision_autonull_nulls_within_one_offset_lsb"), (S, "test_reset_aborts_the_precision_autonull")],
    28: [(P, "test_software_reset_wait")],
    29: [(P, "test_outputs_refresh_at_the_smpl_prd_rate"), (C, "test_sample_period_formula")],
    30: [(P, "test_driver_refuses_forbidden_configurations_without_writing"),
         (C, "test_choose_smpl_prd_never_zero_and_refuses_unreachable_rates"),
         (C, "test_forbidden_filter_combinations_are_refused"),
         (P, "test_sens_avg_writes_never_pass_through_a_forbidden_pair")],
    31: [(S, "test_fir_minus_3_db_points"), (S, "test_fir_is_the_bartlett_window_on_every_output_register")],
    32: [(S, "test_internal_self_test_bit_and_result")],
    33: [(S, "test_manual_stimulus_shifts_the_outputs")],
    34: [(S, "test_data_ready_on_the_chosen_line_once_per_sample")],
    35: [(S, "test_gpio_output_and_input")],
    36: [(S, "test_sleep_for_slp_cnt_and_wake_on_chip_select")],
    37: [(C, "test_raw_integers_equal_the_kernel")],
    38: [(C, "test_raw_integers_equal_the_kernel")],
    39: [(C, "test_known_kernel_deviations_are_flagged_not_failed"),
         (C, "test_kernel_sampling_frequency_attribute_is_flagged"),
         (C, "test_gyro_offsets_flagged_exactly_where_the_kernel_sign_extends_wrongly")],
    40: [(P, "test_probe_accepts_the_part_and_rejects_what_cannot_be_it"),
         (P, "test_models_and_the_unconfirmed_16354_accel_scale")],
}


def test_every_statement_is_mapped() -> None:
    assert sorted(STATEMENT_TESTS) == list(range(1, 41))


@pytest.mark.parametrize("number", sorted(STATEMENT_TESTS))
def test_mapped_tests_exist(number: int) -> None:
    for module, name in STATEMENT_TESTS[number]:
        mod = importlib.import_module(f"tests.{module}")
        assert callable(getattr(mod, name, None)), f"§10.{number}: {module}.{name} does not exist"

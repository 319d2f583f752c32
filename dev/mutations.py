"""The mutation sample of issues 17, 18 (rows "kinds: ...", "layers: ..."), 19 ("physics: ...") and 21 ("package: ...", "cli: ...", "plot: ...", "tune: ...", "sweep: ..."): apply plausible one-line mutations of the numerics and the hard
edges to the library, one at a time, run the tests meant to catch each, and report caught/survived
(the file is restored after each). ``python3 dev/mutations.py [NAME-SUBSTRING ...]``; about 15 min
on a 2-core CPU for all of them. Add a row when you add a guard: (label, file, old line, new line,
tests)."""
import subprocess, sys, pathlib, time
ROOT = pathlib.Path(__file__).resolve().parents[1]
FAST = ["tests/test_verdicts.py", "tests/test_passivity.py", "tests/test_channel.py", "tests/test_lie.py",
        "tests/test_hard_edges.py"]
MUTATIONS = [
    ("port power without V_ad", "tdpa_jax/loops/teleop.py", "-passivity.port_power(force_slave, v_in, coupled)", "-passivity.port_power(force_slave, v_delayed, coupled)", FAST[:1]),
    ("impedance PC sign", "tdpa_jax/loops/teleop.py", "force_master = -force_hat - pc_m.correction", "force_master = -force_hat + pc_m.correction", FAST[:1]),
    ("admittance metric Lambda", "tdpa_jax/loops/teleop.py", "metric_s_inv = jnp.diag(1.0 / params.slave.mass)", "metric_s_inv = jnp.diag(params.slave.mass)", ["tests/test_verdicts.py::test_the_loops_admittance_correction_is_along_the_slaves_inverse_inertia"]),
    ("delay trace one step late", "tdpa_jax/core/channel.py", "trace = params.delay_trace[jnp.minimum(k, params.delay_trace.shape[0] - 1)]", "trace = params.delay_trace[jnp.clip(k - 1, 0, params.delay_trace.shape[0] - 1)]", FAST[:1]),
    ("jitter from 0..J-1", "tdpa_jax/core/channel.py", "jnp.floor(u_jitter * (params.jitter_steps + 1))", "jnp.floor(u_jitter * params.jitter_steps)", FAST[:1]),
    ("A^-1 Taylor coefficient", "tdpa_jax/core/lie.py", "lambda s: 1.0 / 12.0 + s / 720.0", "lambda s: 1.0 / 12.0 + s / 700.0", FAST[:1]),
    ("verdict floor 1e-3", "tdpa_jax/core/verdicts.py", "ENERGY_FLOOR = 1e-9", "ENERGY_FLOOR = 1e-3", FAST[:1]),
    ("x~_sd integrates V_sd", "tdpa_jax/loops/teleop.py", "x_delayed = state.x_delayed + dt * v_delayed", "x_delayed = state.x_delayed + dt * v_ref", FAST[:1]),
    ("termination power pre-PC", "tdpa_jax/loops/teleop.py", "vdot(force_slave, v_ref), spring_sampling)", "vdot(force_slave, v_in), spring_sampling)", FAST[:1]),
    ("stable ratio 1e6", "tdpa_jax/core/verdicts.py", "STORED_ENERGY_RATIO = 10.0", "STORED_ENERGY_RATIO = 1e6", FAST[:1]),
    ("finite ignores metrics", "tdpa_jax/core/verdicts.py", "            ok = ok & jnp.all(jnp.isfinite(value), axis=tuple(range(ok.ndim, value.ndim)))", "            ok = ok", FAST[:1]),
    ("rounding allowance for unstable runs", "tdpa_jax/core/verdicts.py", "scale = jnp.where(stable, summary.energy_throughput, 0.0)", "scale = summary.energy_throughput", FAST[:1]),
    ("PD default feedforward 1", "tdpa_jax/io/config.py", "    feedforward: Prob = 0.0", "    feedforward: Prob = 1.0", FAST[:1]),
    ("PD damping sign", "tdpa_jax/devices/euclidean.py", "damping_velocity = params.feedforward * v_ref - state.velocity", "damping_velocity = params.feedforward * v_ref + state.velocity", FAST[:1]),
    ("stored energy without wall", "tdpa_jax/loops/teleop.py", " + 0.5 * params.wall.stiffness * pen * pen", "", FAST[:1]),
    ("operator work sign", "tdpa_jax/core/verdicts.py", "dt * jnp.maximum(operator_power, 0.0)", "dt * jnp.maximum(-operator_power, 0.0)", FAST[:1]),
    ("stability check off by default", "tdpa_jax/io/config.py", 'stability_check: Literal["error", "warn", "off"] = "error"', 'stability_check: Literal["error", "warn", "off"] = "off"', FAST[:1]),
    ("stability radius: implicit damping as explicit", "tdpa_jax/io/config.py", "    s = 1.0 / (1.0 + dt * implicit_damping / mass)", "    s = 1.0", FAST[:1]),
    ("one-case vmap fallback dropped", "tdpa_jax/kinds/scenario.py", "        shared[0] = False", "        pass", FAST[:1]),
    ("chmod dropped", "tdpa_jax/io/storage.py", "        os.chmod(tmp, 0o666 & ~current_umask())\n", "", FAST[4:]),
    ("strict json allows nan", "tdpa_jax/io/storage.py", "        nonfinite.append(path)\n        return None", "        nonfinite.append(path)\n        return obj", FAST[4:]),
    ("name check dropped", "tdpa_jax/io/config.py", '    if not isinstance(name, str) or not SAFE_NAME.fullmatch(name) or ".." in name:', '    if False:', FAST[4:]),
    ("chunk hash not checked", "tdpa_jax/engines/sweep.py", '    if info.get("results_hash") != run_hash:', '    if False:', FAST[4:]),
    ("precision not in hash", "tdpa_jax/engines/sweep.py", '"precision": resolved_precision(precision),\n           "draws"', '"draws"', FAST[4:]),
    ("lock dropped", "tdpa_jax/io/storage.py", "            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)", "            pass", FAST[4:]),
    ("tmp cleanup dropped", "tdpa_jax/io/storage.py", "            tmp.unlink()\n", "            pass\n", FAST[4:]),
    ("tau_mu missing N^T mu_nx V", "tdpa_jax/slaves/sam/wbc.py", "(wb.J_tool.T @ wb.mu_xn_Vn + wb.N.T @ wb.mu_nx_V)", "(wb.J_tool.T @ wb.mu_xn_Vn)", ["tests/test_sam_wbc.py::test_decoupling_of_the_nullspace_dynamics"]),
    ("SE(3) port power without V_ad", "tdpa_jax/loops/se3_teleop.py", "-passivity.port_power(force_slave, v_in, coupled)", "-passivity.port_power(force_slave, lie.adjoint(lie.inverse(g_drift)) @ v_delayed, coupled)", ["tests/test_device_teleop.py::test_se3_network_absorbs_energy_at_every_step"]),
    ("SE(3) termination power pre-PC", "tdpa_jax/loops/se3_teleop.py", "jnp.dot(force_slave, V_ref), spring_sampling)", "jnp.dot(force_slave, v_in), spring_sampling)", ["tests/test_device_teleop.py::test_se3_slave_termination_audit"]),
    ("figure workers: files in completion order", "tdpa_jax/io/figure_workers.py", "        return {name: done[name] for name in figures}", "        return done", ["tests/test_plots.py::test_figures_drawn_by_worker_processes_are_the_same_files_in_the_same_order"]),
    ("figure workers: a worker draws another entry", "tdpa_jax/io/figure_workers.py", "                submitted[name] = self._pool.submit(plots.encode, figures[name], fmt)", "                submitted[name] = self._pool.submit(plots.encode, figures[lazy[0]] if lazy else figures[name], fmt)", ["tests/test_plots.py::test_figures_drawn_by_worker_processes_are_the_same_files_in_the_same_order"]),
    ("SE(3) limits: PO ignores the clipped wrench", "tdpa_jax/loops/se3_teleop.py", "dt * passivity.port_power(-wrench_port - force_hat, v_master, coupled), dissipated_m)", "dt * passivity.port_power(-wrench_port - force_hat, v_master, coupled) * 0 + dissipated_m, dissipated_m)", ["tests/test_device_teleop.py::test_device_limits_are_never_exceeded_and_the_observer_counts_the_applied_wrench"]),
    ("SE(3) limits: saturation test inverted", "tdpa_jax/devices/cartesian.py", "        over = norm > limit", "        over = norm < limit", ["tests/test_device_teleop.py::test_device_limits_are_never_exceeded_and_the_observer_counts_the_applied_wrench"]),
    ("SE(3) limits: slave device unlimited", "tdpa_jax/loops/se3_teleop.py", "        return cartesian.saturate(wrench, params.device)", "        return wrench, jnp.array(False)", ["tests/test_device_teleop.py::test_device_limits_are_never_exceeded_and_the_observer_counts_the_applied_wrench"]),
    ("SE(3) limits: filtered master unclipped", "tdpa_jax/loops/se3_teleop.py", "        wrench_master, saturated_master = cartesian.saturate(wrench_master, params.master)", "        saturated_master = jnp.array(False)", ["tests/test_device_teleop.py::test_device_limits_are_never_exceeded_and_the_observer_counts_the_applied_wrench"]),
    ("schedule: no margin from the range's ends", "tdpa_jax/core/schedule.py", "MARGIN = 1e-6  # K stays in [2e-6, 2 - 2e-6]", "MARGIN = 0.0", ["tests/test_schedule.py::test_the_gain_stays_inside_349_for_any_input_and_parameters"]),
    ("compare: the margin as a mean", "tdpa_jax/engines/tune.py", 'float(np.min(v) if term == "min_passivity_margin" else np.mean(v))', "float(np.mean(v))", ["tests/test_schedule.py::test_tdpa_jax_tune_learns_a_schedule_and_reports_it"]),
    ("compare: constants only to first order", "tdpa_jax/engines/tune.py", "spread=0.0 if exactly_constant else schedule.SPREAD", "spread=schedule.SPREAD", ["tests/test_schedule.py::test_tdpa_jax_tune_learns_a_schedule_and_reports_it"]),
    ("paired: the difference reversed", "tdpa_jax/engines/tune.py", 'diff = tuned - np.asarray(per_scenario[f"{policy}_objective"], float)', 'diff = np.asarray(per_scenario[f"{policy}_objective"], float) - tuned', ["tests/test_schedule.py::test_tdpa_jax_tune_learns_a_schedule_and_reports_it"]),
    ("SE(3) schedule: k_R from K_T's network", "tdpa_jax/loops/se3_teleop.py", "k_rot = schedule.gain(params.schedule_rot, inputs)", "k_rot = schedule.gain(params.schedule_trans, inputs)", ["tests/test_schedule.py::test_the_se3_schedules_tune_from_the_cli_and_stay_inside_349"]),
    ("schedule: the loop ignores it", "tdpa_jax/loops/teleop.py", "    if not config.gain_schedule:\n        return params.comp_gain", "    if True:\n        return params.comp_gain", ["tests/test_schedule.py"]),
    ("PO from the cumulative sums", "tdpa_jax/core/passivity.py", "    return port.residual + (energy_in_remote - port.received) - port.out_step", "    return energy_in_remote - port.energy_out + port.energy_pc", ["tests/test_tune.py::test_float32_gradients_are_finite_and_follow_float64"]),
    ("PCs: no rounding allowance", "tdpa_jax/core/verdicts.py", "    return 0.25 * passivity_tolerance(energy_scale, dtype)", "    return 0.0 * passivity_tolerance(energy_scale, dtype)", ["tests/test_teleop.py::test_transparency_at_zero_delay"]),
    ("PO residual without the dissipation", "tdpa_jax/core/passivity.py", "residual=observed + dissipated,", "residual=observed,", ["tests/test_passivity.py"]),
    ("PC gain as deficit / (dT |x|^2)", "tdpa_jax/core/passivity.py", "safe_div(deficit / dt, norm_sq, threshold=tiny(norm_sq.dtype))", "safe_div(deficit, dt * norm_sq, threshold=dt * tiny(norm_sq.dtype))", ["tests/test_tune.py::test_float32_gradients_are_finite_and_follow_float64"]),
    ("checkpoint history length unchecked", "tdpa_jax/engines/tune.py", "or len(history) != iteration:", ":", FAST[4:]),
    ("kinds: loss shorthand applied first", "tdpa_jax/kinds/se3_common.py", 'key=lambda item: item[0] == "loss"', 'key=lambda item: item[0] != "loss"', ["tests/test_kinds.py::test_vectorised_chunk_parameters_equal_the_case_by_case_ones"]),
    ("kinds: SAM stiffness only in the PD", "tdpa_jax/kinds/sam_teleop.py", '"slave.k_v": (("slave_pd", "k_v"), ("slave", "wbc", "k_v")),', '"slave.k_v": ("slave_pd", "k_v"),', ["tests/test_kinds.py::test_vectorised_chunk_parameters_equal_the_case_by_case_ones"]),
    ("kinds: K_T ignores the compensator", "tdpa_jax/kinds/se3_common.py", "K_trans=np.where(se3, K_T, 0.0)[:, None, None] * np.eye(3))", "K_trans=K_T[:, None, None] * np.eye(3))", ["tests/test_kinds.py::test_vectorised_chunk_parameters_equal_the_case_by_case_ones"]),
    ("kinds: static field swept", "tdpa_jax/engines/sampling.py", "        if name in support.static_fields:", "        if False:", ["tests/test_kinds.py::test_bad_sam_sweeps_name_the_field"]),
    ("kinds: endpoint without its requirement", "tdpa_jax/engines/sampling.py", "                over = _deep_merge(over, _dotted(other, value))", "                pass", ["tests/test_kinds.py::test_a_gain_swept_with_the_compensator_is_validated_with_the_compensator_on"]),
    ("kinds: no barrier before the merge", "tdpa_jax/engines/sweep.py", '        multihost_utils.sync_global_devices("tdpa_jax.engines.sweep: chunks written")', "        pass", ["tests/test_kinds.py::test_two_processes_through_the_cli_write_the_one_process_table"]),
    ("kinds: process id off by one", "tdpa_jax/cli.py", "not 0 <= args.process_id < args.num_processes:", "not 0 <= args.process_id <= args.num_processes:", ["tests/test_kinds.py::test_distributed_options_are_checked_before_anything_runs"]),
    ("kinds: SE(3) rate term dropped", "tdpa_jax/kinds/se3_common.py", "                acc_rate + smooth_norm_p((force - previous) / config.dt), force), None", "                acc_rate, force), None", ["tests/test_kinds.py::test_se3_force_rate_term_is_the_smooth_peak_of_the_recorded_force_rate"]),
    ("kinds: tuned k_R not applied", "tdpa_jax/kinds/se3_common.py", "            params = params._replace(k_rot=jnp.asarray(value, params.k_rot.dtype))", "            pass", ["tests/test_kinds.py::test_tuned_gains_land_in_every_parameter_they_stand_for"]),
    ("kinds: thrust fraction > 1", "tdpa_jax/kinds/sam_teleop.py", '(df["slave_feasible_fraction"] >= 1.0).mean()', '(df["slave_feasible_fraction"] > 1.0).mean()', ["tests/test_kinds.py::test_sam_sweep_killed_after_a_chunk_resumes_to_the_same_table"]),
    ("kinds: wbc thrust verdict strict", "tdpa_jax/kinds/sam_wbc.py", "(summary.thrust_feasible_fraction >= 1.0)", "(summary.thrust_feasible_fraction > 1.0)", ["tests/test_kinds.py::test_wbc_sweep_samples_into_the_controller_and_plant_and_checks_against_a_baseline"]),
    ("kinds: wbc projection not sampled", "tdpa_jax/kinds/sam_wbc_study.py", 'null_space_projection=float(case.projection == "nullspace")', "null_space_projection=1.0", ["tests/test_kinds.py::test_wbc_sweep_samples_into_the_controller_and_plant_and_checks_against_a_baseline"]),
    ("kinds: verdict fractions dropped", "tdpa_jax/engines/sweep.py", 'for name in support.verdicts()[1] if df[name].dtype == bool}', 'for name in support.verdicts()[1] if False}', ["tests/test_kinds.py::test_wbc_sweep_samples_into_the_controller_and_plant_and_checks_against_a_baseline"]),
    ("kinds: a metric named as a case field", "tdpa_jax/kinds/sam_wbc.py", "    mean_tau_mu: Any", "    tau_mu: Any", ["tests/test_kinds.py::test_each_kind_declares_its_loops_summary"]),
    ("layers: a loop imports a slave", "tdpa_jax/loops/teleop.py", "from ..core.scanning import recorded_scan\n", "from ..core.scanning import recorded_scan\nfrom ..slaves.sam import plant  # noqa: F401\n", ["tests/test_kinds.py::test_every_kind_is_registered_and_no_import_runs_up_a_layer"]),
    ("package: model not package data", "pyproject.toml", '"slaves/sam/models/*.xml",', '', ["tests/test_packaging.py"]),
    ("package: the model beside the source tree (as before)", "tdpa_jax/slaves/sam/plant.py", 'DEFAULT_MODEL = Path(str(files("tdpa_jax.slaves.sam").joinpath("models", "sam.xml")))', 'DEFAULT_MODEL = Path(__file__).resolve().parents[3] / "models" / "sam.xml"', ["tests/test_packaging.py::test_an_installed_wheel_loads_the_sam_model_and_every_builtin_from_its_own_files"]),
    ("cli: --set keeps only the last", "tdpa_jax/io/config.py", "        merged = _deep_merge(merged, table)", "        merged = table", ["tests/test_config.py::test_set_overrides_are_toml_keys_and_values_validated_like_the_file"]),
    ("cli: another study's --out accepted", "tdpa_jax/io/config.py", "        if previous is not None and previous != study_name:", "        if False:", ["tests/test_config.py::test_a_run_records_its_provenance_and_never_mixes_with_another_runs_files"]),
    ("cli: stale files kept", "tdpa_jax/kinds/euclidean_study.py", "    for name in previous - set(files):", "    for name in set():", ["tests/test_config.py::test_a_run_records_its_provenance_and_never_mixes_with_another_runs_files"]),
    ("cli: idle operator not warned", "tdpa_jax/io/config.py", "    return bool(constant and np.all(target == np.asarray(case.x0, float)))", "    return False", ["tests/test_config.py::test_the_readme_study_runs_with_nonzero_metrics_and_an_idle_operator_is_warned_about"]),
    ("cli: base merged the wrong way", "tdpa_jax/kinds/registry.py", "    return _deep_merge(study_table(base_path, _seen + (path.resolve(),)), raw)", "    return _deep_merge(raw, study_table(base_path, _seen + (path.resolve(),)))", ["tests/test_config.py::test_a_study_inherits_from_its_base"]),
    ("cli: -q keeps info", "tdpa_jax/cli.py", "    level = logging.WARNING if args.quiet else", "    level = logging.INFO if args.quiet else", ["tests/test_config.py::test_quiet_keeps_only_warnings_and_verbose_adds_detail"]),
    ("plot: trajectories not saved", "tdpa_jax/kinds/euclidean_study.py", "    np.savez_compressed(buf, **traj)", "    np.savez_compressed(buf)", ["tests/test_config.py::test_plot_redraws_a_runs_figures_from_its_files_alone"]),
    ("plot: envelope low takes the max", "tdpa_jax/core/scanning.py", "(state, jax.tree.map(jnp.minimum, low, out), jax.tree.map(jnp.maximum, high, out), out)", "(state, jax.tree.map(jnp.maximum, low, out), jax.tree.map(jnp.maximum, high, out), out)", ["tests/test_plots.py::test_the_envelope_keeps_every_windows_extremes_and_the_trace_is_drawn_through_them"]),
    ("plot: envelope sample is the window's first step", "tdpa_jax/core/scanning.py", "            return (state, jax.tree.map(jnp.minimum, low, out), jax.tree.map(jnp.maximum, high, out), out), None", "            return (state, jax.tree.map(jnp.minimum, low, out), jax.tree.map(jnp.maximum, high, out), jax.tree.map(lambda a, b: jnp.where(jnp.all(a == 0), b, a), _last, out)), None", ["tests/test_plots.py::test_the_envelope_keeps_every_windows_extremes_and_the_trace_is_drawn_through_them"]),
    ("plot: trace ignores the envelope", "tdpa_jax/io/plots.py", '    if key + "_min" in traj and key + "_max" in traj:', '    if False:', ["tests/test_plots.py::test_the_envelope_keeps_every_windows_extremes_and_the_trace_is_drawn_through_them"]),
    ("plot: study figures without the envelope", "tdpa_jax/kinds/euclidean_study.py", "cfg = scenario.loop_config(study, record_envelope=True)", "cfg = scenario.loop_config(study)", ["tests/test_config.py::test_plot_redraws_a_runs_figures_from_its_files_alone"]),
    ("plot: grid lines averaged over every group", "tdpa_jax/io/plots.py", "    for key, sub in (df.groupby(groups) if groups is not None else [(None, df)]):\n        stats", "    for key, sub in [(None, df)]:\n        stats", ["tests/test_plots.py::test_grid_axes_get_metric_lines_and_every_swept_axis_its_unit"]),
    ("plot: translational unit for the rotary task", "tdpa_jax/engines/reference.py", "            return alternatives[0] if rotary or len(alternatives) == 1 else alternatives[1]", "            return alternatives[-1]", ["tests/test_plots.py::test_grid_axes_get_metric_lines_and_every_swept_axis_its_unit"]),
    ("tune: held-out table labels swapped", "tdpa_jax/engines/tune.py", '    for label, th in (("initial", theta_start), ("tuned", theta)):\n        for which, fn in (("train", problem.evaluate_train), ("holdout", problem.evaluate_holdout)):\n            J, terms = fn(th)\n            rows[f"{label}_{which}"] = {**_scalar_terms(terms), "objective": float(J)}\n            if which == "holdout":\n                per_scenario.update({f"{label}_{k}"', '    for label, th in (("initial", theta_start), ("tuned", theta)):\n        for which, fn in (("train", problem.evaluate_train), ("holdout", problem.evaluate_holdout)):\n            J, terms = fn(th)\n            rows[f"{label}_{which}"] = {**_scalar_terms(terms), "objective": float(J)}\n            if which == "holdout":\n                per_scenario.update({f"{dict(initial=\'tuned\', tuned=\'initial\')[label]}_{k}"', ["tests/test_tune.py::test_tuning_lowers_the_objective_and_beats_the_start_on_held_out_scenarios"]),
    ("sweep: --set loses to [quick]", "tdpa_jax/engines/sampling.py", "    if quick and overrides:  # an explicit --set wins over the [quick] table's size", "    if False:", ["tests/test_config.py::test_set_overrides_are_toml_keys_and_values_validated_like_the_file"]),
    ("plot: the library switches the backend", "tdpa_jax/io/plots.py", "    fig = Figure(figsize=figsize)", "    import matplotlib; matplotlib.use(\"Agg\"); fig = Figure(figsize=figsize)", ["tests/test_packaging.py::test_figures_leave_the_users_matplotlib_backend_and_pyplot_alone"]),
    ("limits: master PO counts the commanded torque", "tdpa_jax/loops/teleop.py", "    dissipated_m = jnp.where(saturated_master,", "    dissipated_m = jnp.where(False,", ["tests/test_teleop.py::test_master_torque_limit_the_po_counts_the_applied_torque"]),
    ("limits: slave not clipped", "tdpa_jax/loops/teleop.py", "        euclidean.pd_force(state.x_ref, state.v_ref, state.slave, params.slave_pd), params.slave)", "        euclidean.pd_force(state.x_ref, state.v_ref, state.slave, params.slave_pd), params.slave._replace(force_limit=params.slave.force_limit * jnp.inf))", ["tests/test_studies.py::test_device_torque_limits_are_never_exceeded_and_the_accumulator_saturates"]),
    ("contacts: no debounce", "tdpa_jax/core/contacts.py", "    begins = penetrating & ~log.in_contact", "    begins = penetrating & ~(penetrating & False)", ["tests/test_claims.py::test_contacts_debounce_onsets_and_peaks"]),
    ("contacts: trend sign", "tdpa_jax/core/contacts.py", "    return jnp.where(n >= 2, cov / jnp.where(n >= 2, var, 1.0), 0.0)", "    return jnp.where(n >= 2, -cov / jnp.where(n >= 2, var, 1.0), 0.0)", ["tests/test_claims.py::test_trend_is_the_least_squares_slope_of_the_recorded_contacts"]),
    ("claims: spike threshold", "tdpa_jax/core/claims.py", 'm[g]["peak_slave_force"], 3.0)', 'm[g]["peak_slave_force"], 0.3)', ["tests/test_claims.py::test_claims_hold_on_a_case_made_to_hold_them_and_each_fails_where_its_quantity_does"]),
    ("se3 ports: wrench not dual-mapped", "tdpa_jax/loops/se3_teleop.py", "ports.ref_to_delayed_wrench @ wrench_ref, k,", "wrench_ref, k,", ["tests/test_se3_ports.py::test_device_slave_ports_balance_at_zero_delay_under_drift"]),
    ("se3 ports: tool-frame wrench at the slave port", "tdpa_jax/loops/se3_teleop.py", "    wrench_ref = ports.tool_to_ref_wrench @ force_slave", "    wrench_ref = force_slave", ["tests/test_se3_ports.py::test_slave_port_power_is_the_rate_of_the_pd_springs_energy"]),
    ("physics: rotors not clamped", "tdpa_jax/slaves/sam/physics.py", "        rotor.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE", "        rotor.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE", ["tests/test_sam_physics.py::test_no_actuator_is_ever_driven_beyond_its_limit"]),
    ("physics: cable force not compensated", "tdpa_jax/slaves/sam/physics.py", "    command = tau - state.suspension_force", "    command = tau", ["tests/test_sam_physics.py::test_cables_carry_the_weight_at_rest"]),
    ("physics: rotor drag sign", "tdpa_jax/slaves/sam/physics.py", "        rotor.gear = [0.0, 0.0, 1.0, 0.0, 0.0, signs[k] * g.drag_ratio]", "        rotor.gear = [0.0, 0.0, 1.0, 0.0, 0.0, g.drag_ratio]", ["tests/test_sam_physics.py::test_mujoco_and_controller_model_plants_agree_without_mismatch"]),
    ("physics: payload not applied", "tdpa_jax/slaves/sam/physics.py", "    mass = (mx.body_mass * scale).at[h.payload].set(p.payload_mass)", "    mass = (mx.body_mass * scale).at[h.payload].set(0.0)", ["tests/test_sam_physics.py::test_a_payload_raises_the_tracking_error"]),
    ("physics: contact wrench in the world frame", "tdpa_jax/slaves/sam/physics.py", "jnp.concatenate([R.T @ torque, R.T @ f[:3]])", "jnp.concatenate([torque, f[:3]])", ["tests/test_sam_physics.py::test_static_press_contact_force_matches_mujoco_c"]),
    ("physics: cable rest length unstretched", "tdpa_jax/slaves/sam/physics.py", "    return lengths - tensions / stiffness, tensions", "    return lengths, tensions", ["tests/test_sam_physics.py::test_cable_rest_lengths_balance_the_weight"]),
    ("physics: the loop's wall instead of MuJoCo's contact", "tdpa_jax/loops/se3_teleop.py", "    wrench_env = report.wrench_env", "    wrench_env = wrench_wall", ["tests/test_sam_teleop.py::test_mujoco_plant_drift_derivatives_in_k_R_and_K_T_match_finite_differences"]),
    ("physics: arm torque limits not required", "tdpa_jax/slaves/sam/physics.py", "        if actuator.ctrllimited == mujoco.mjtLimited.mjLIMITED_FALSE or not actuator.ctrlrange[1] > actuator.ctrlrange[0]:", "        if False:", ["tests/test_sam_physics.py::test_a_model_without_the_arms_torque_limits_is_refused"]),
    ("physics: plant error accepted on the controller-model plant", "tdpa_jax/kinds/sam_wbc_study.py", '    if sim is not None and sim.plant == "controller-model":', "    if False:", ["tests/test_sam_physics.py::test_plant_errors_need_the_mujoco_plant"]),
]
only = sys.argv[1:]
results = []
for name, path, old, new, tests in MUTATIONS:
    if only and not any(o in name for o in only):
        continue
    p = ROOT / path
    src = p.read_text()
    assert src.count(old) == 1, (name, src.count(old))
    p.write_text(src.replace(old, new))
    t0 = time.time()
    try:
        r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests], cwd=ROOT,
                           capture_output=True, text=True, timeout=900)
        caught = r.returncode != 0
        last = [l for l in r.stdout.splitlines() if l.startswith("FAILED")][:1]
    finally:
        p.write_text(src)
    results.append((name, caught, last))
    print(f"{'CAUGHT  ' if caught else 'SURVIVED'} {name} ({time.time() - t0:.0f} s) {last}", flush=True)
print(f"{sum(c for _, c, _ in results)} of {len(results)} caught")

"""The DuckDB schema, as ordered, named migration steps recorded in ``schema_migrations``.

Each step runs once, inside the transaction that records it.  A store whose newest recorded
step is unknown to this fscuc was written by a newer version and is refused, not touched.
The README's "Store schema" section documents these tables.
"""
from __future__ import annotations

MIGRATIONS: list[tuple[str, str]] = [
    ("0001_core", """
    CREATE TABLE studies (
        study_hash VARCHAR PRIMARY KEY,   -- content hash of the normalised study
        name VARCHAR, path VARCHAR, toml VARCHAR, seed BIGINT, limit_hz DOUBLE,
        created_at TIMESTAMP DEFAULT current_timestamp);
    CREATE TABLE runs (
        run_id VARCHAR PRIMARY KEY, study_hash VARCHAR, started_at TIMESTAMP,
        finished_at TIMESTAMP, status VARCHAR, fscuc_version VARCHAR,
        plugin_versions MAP(VARCHAR, VARCHAR), computed VARCHAR[], reused VARCHAR[],
        failed VARCHAR[], argv VARCHAR);
    -- Which stored item (by content key) fills which slot of a study.
    CREATE TABLE study_items (
        study_hash VARCHAR, stage VARCHAR, item VARCHAR, key VARCHAR,
        PRIMARY KEY (study_hash, stage, item));
    CREATE TABLE datasets (
        dataset_key VARCHAR PRIMARY KEY, study_hash VARCHAR, run_id VARCHAR,
        system_hash VARCHAR, system_name VARCHAR, simulator VARCHAR, simulator_version VARCHAR,
        simulator_params VARCHAR, sampler_params VARCHAR, contingencies VARCHAR, seed BIGINT,
        n_points INTEGER, n_samples INTEGER, n_converged INTEGER, wall_s DOUBLE,
        unit_names VARCHAR[], created_at TIMESTAMP DEFAULT current_timestamp);
    CREATE TABLE samples (
        dataset_key VARCHAR, sample_idx INTEGER, point_idx INTEGER,
        commitment TINYINT[], dispatch_mw DOUBLE[], wind_mw DOUBLE[], load_mw DOUBLE,
        tripped INTEGER, lost_mw DOUBLE,
        nadir_hz DOUBLE, coi_nadir_hz DOUBLE, rocof_hz_s DOUBLE, qss_hz DOUBLE,
        t_nadir_s DOUBLE, nadir_bus INTEGER, converged BOOLEAN, wall_s DOUBLE,
        PRIMARY KEY (dataset_key, sample_idx));
    CREATE TABLE models (
        model_key VARCHAR PRIMARY KEY, dataset_key VARCHAR, study_hash VARCHAR, run_id VARCHAR,
        name VARCHAR, predictor VARCHAR, predictor_version VARCHAR, loss VARCHAR,
        loss_version VARCHAR, params VARCHAR, loss_params VARCHAR, feature_set VARCHAR,
        output VARCHAR, bound DOUBLE, limit_hz DOUBLE, margin_kind VARCHAR, margin_hz DOUBLE,
        hidden INTEGER[], n_parameters INTEGER, train_s DOUBLE, info VARCHAR, seed BIGINT,
        created_at TIMESTAMP DEFAULT current_timestamp);
    CREATE TABLE model_layers (
        model_key VARCHAR, layer_idx INTEGER, n_out INTEGER, n_in INTEGER,
        weight DOUBLE[], bias DOUBLE[], PRIMARY KEY (model_key, layer_idx));
    CREATE TABLE metrics (
        model_key VARCHAR, split VARCHAR, n INTEGER, mae_hz DOUBLE, rmse_hz DOUBLE, r2 DOUBLE,
        conservative_share DOUBLE, max_over_prediction_hz DOUBLE, false_secure_rate DOUBLE,
        false_alarm_rate DOUBLE, PRIMARY KEY (model_key, split));
    CREATE TABLE solves (
        solve_key VARCHAR PRIMARY KEY, study_hash VARCHAR, run_id VARCHAR, case_name VARCHAR,
        model_key VARCHAR, backend VARCHAR, backend_version VARCHAR, formulation VARCHAR,
        criterion VARCHAR, settings VARCHAR, status VARCHAR, objective DOUBLE,
        best_bound DOUBLE, gap DOUBLE, wall_s DOUBLE, first_incumbent_s DOUBLE, nodes BIGINT,
        root_lp DOUBLE, n_vars INTEGER, n_binaries INTEGER, n_constraints INTEGER,
        neurons_total INTEGER, neurons_folded INTEGER, exactness_err DOUBLE,
        kinetic_energy_mws DOUBLE[], message VARCHAR, seed BIGINT, info VARCHAR,
        created_at TIMESTAMP DEFAULT current_timestamp);
    CREATE TABLE schedules (
        solve_key VARCHAR, hour INTEGER, unit INTEGER, unit_name VARCHAR,
        commitment TINYINT, dispatch_mw DOUBLE, PRIMARY KEY (solve_key, hour, unit));
    CREATE TABLE solve_hours (
        solve_key VARCHAR, hour INTEGER, load_mw DOUBLE, wind_available_mw DOUBLE,
        wind_used_mw DOUBLE, shed_mw DOUBLE, predicted DOUBLE[],
        PRIMARY KEY (solve_key, hour));
    CREATE TABLE validations (
        validation_key VARCHAR PRIMARY KEY, solve_key VARCHAR, study_hash VARCHAR,
        run_id VARCHAR, simulator VARCHAR, simulator_version VARCHAR, criterion VARCHAR,
        limit_hz DOUBLE, n_checks INTEGER, violations INTEGER, violation_hours INTEGER,
        min_nadir_hz DOUBLE, n_unconverged INTEGER, wall_s DOUBLE, seed BIGINT,
        created_at TIMESTAMP DEFAULT current_timestamp);
    CREATE TABLE validation_checks (
        validation_key VARCHAR, hour INTEGER, tripped INTEGER, lost_mw DOUBLE,
        nadir_hz DOUBLE, margin_hz DOUBLE, violation BOOLEAN, converged BOOLEAN,
        PRIMARY KEY (validation_key, hour, tripped));
    CREATE TABLE failures (
        run_id VARCHAR, study_hash VARCHAR, stage VARCHAR, item VARCHAR, key VARCHAR,
        plugin VARCHAR, error VARCHAR, failed_at TIMESTAMP DEFAULT current_timestamp);
    """),
    ("0002_fidelity", """
    -- Dataset points re-simulated with another simulator: how far apart two simulators are.
    CREATE TABLE fidelity (
        fidelity_key VARCHAR PRIMARY KEY, dataset_key VARCHAR, study_hash VARCHAR,
        run_id VARCHAR, reference VARCHAR, reference_version VARCHAR, simulator VARCHAR,
        simulator_version VARCHAR, n_points INTEGER, n_both_converged INTEGER,
        mae_hz DOUBLE, bias_hz DOUBLE, max_abs_err_hz DOUBLE, corr DOUBLE, wall_s DOUBLE,
        seed BIGINT, created_at TIMESTAMP DEFAULT current_timestamp);
    CREATE TABLE fidelity_points (
        fidelity_key VARCHAR, sample_idx INTEGER, nadir_hz DOUBLE, reference_nadir_hz DOUBLE,
        converged BOOLEAN, PRIMARY KEY (fidelity_key, sample_idx));
    """),
    ("0003_item_status", """
    -- What a study's slot holds.  status: 'done' (key holds this study's current result),
    -- 'failed' (its plugin raised in run run_id: plugin, error), 'skipped' (an input of it
    -- failed or is missing: error says which), 'pending' (the key the study now expects
    -- differs, e.g. after a plugin version bump: not computed yet).  key is NULL unless
    -- 'done', so nothing reads an older result through a slot.
    ALTER TABLE study_items ADD COLUMN status VARCHAR;
    ALTER TABLE study_items ADD COLUMN plugin VARCHAR;
    ALTER TABLE study_items ADD COLUMN error VARCHAR;
    ALTER TABLE study_items ADD COLUMN run_id VARCHAR;
    UPDATE study_items SET status = CASE WHEN key IS NULL THEN 'pending' ELSE 'done' END;
    -- Each study's current results (what `fscuc report` shows), for `fscuc sql`.
    """ + "".join(f"""
    CREATE VIEW current_{table} AS SELECT s.name AS study, i.study_hash, i.item, t.*
        EXCLUDE (study_hash) FROM study_items i JOIN studies s USING (study_hash)
        JOIN {table} t ON t.{stage}_key = i.key WHERE i.stage = '{stage}';"""
                  for stage, table in (("dataset", "datasets"), ("model", "models"),
                                       ("solve", "solves"), ("validation", "validations"))) + """
    """),
    ("0004_farm_wind_coverage", """
    -- The wind the MILP dispatched per farm (the validation re-simulates exactly it), and the
    -- share of a learned case's secured trips inside its training data's support.
    ALTER TABLE solve_hours ADD COLUMN wind_farm_mw DOUBLE[];
    ALTER TABLE solves ADD COLUMN coverage DOUBLE;
    """),
    ("0005_closed_loop", """
    -- A closed-loop round of a case: the previous round's schedule re-simulated by the loop's
    -- simulator (every trip its criterion and the near-tie rule secure) and, unless it had no
    -- violation (converged: the loop stops), the points added to the training data: the
    -- schedule's trips and perturbed neighbours of its hours of interest.  prev_mae_hz /
    -- prev_bias_hz: the previous round's model on the added points (predicted - true), the
    -- error where the optimiser went.  Round r's model, solve and validations are the study
    -- items 'CASE#r' (validations 'CASE#r@SIMULATOR').
    CREATE TABLE loop_rounds (
        loop_key VARCHAR PRIMARY KEY, study_hash VARCHAR, run_id VARCHAR, case_name VARCHAR,
        round INTEGER, parent_solve_key VARCHAR, prev_model_key VARCHAR, simulator VARCHAR,
        simulator_version VARCHAR, params VARCHAR, n_checks INTEGER, violation_hours INTEGER,
        unchecked_hours INTEGER, converged BOOLEAN, n_hours_of_interest INTEGER,
        n_points INTEGER, prev_mae_hz DOUBLE, prev_bias_hz DOUBLE, wall_s DOUBLE, seed BIGINT,
        created_at TIMESTAMP DEFAULT current_timestamp);
    CREATE TABLE loop_points (
        loop_key VARCHAR, sample_idx INTEGER, hour INTEGER, kind VARCHAR,
        commitment TINYINT[], dispatch_mw DOUBLE[], wind_mw DOUBLE[], load_mw DOUBLE,
        tripped INTEGER, lost_mw DOUBLE, nadir_hz DOUBLE, converged BOOLEAN,
        prev_predicted_hz DOUBLE, PRIMARY KEY (loop_key, sample_idx));
    CREATE VIEW current_loop_rounds AS SELECT s.name AS study, i.study_hash, i.item, t.*
        EXCLUDE (study_hash) FROM study_items i JOIN studies s USING (study_hash)
        JOIN loop_rounds t ON t.loop_key = i.key WHERE i.stage = 'loop';
    """),
    ("0006_solve_seed_of_its_model", """
    -- solves.seed / validations.seed: the study seed the result derives from, through its
    -- model (whose key holds the seed).  A case without a model takes no seed: its solve key
    -- has none, so studies of any seed share one solve and its validations; they kept the
    -- seed of whichever study came first.  Now NULL (a study's own seed: join study_items
    -- and studies).
    UPDATE validations SET seed = NULL
        WHERE solve_key IN (SELECT solve_key FROM solves WHERE model_key IS NULL);
    UPDATE solves SET seed = NULL WHERE model_key IS NULL;
    """),
    ("0007_loop_checks", """
    -- A closed-loop round's schedule re-simulated by its check simulators other than the
    -- loop's own (whose results are the round's 'schedule' loop_points, same sample_idx): a
    -- trip violates when any of them finds it below the target.  Stored with the added
    -- points, so only for rounds that did not converge.  loop_rounds.check_simulators: the
    -- loop's simulator first (NULL: rounds stored before, checked by it alone).
    CREATE TABLE loop_checks (
        loop_key VARCHAR, simulator VARCHAR, simulator_version VARCHAR, sample_idx INTEGER,
        hour INTEGER, tripped INTEGER, nadir_hz DOUBLE, converged BOOLEAN,
        PRIMARY KEY (loop_key, simulator, sample_idx));
    ALTER TABLE loop_rounds ADD COLUMN check_simulators VARCHAR[];
    """),
    ("0008_loop_pins", """
    -- A closed-loop round with `pin = true`: each violating hour of the previous schedule
    -- redispatched by simulation (fscuc/redispatch.py; commitment, wind and shed kept).
    -- status 'secure': the point (commitment, dispatch_mw, wind_mw per farm) is pinned in
    -- this and every later round's solve; start_nadir_hz / nadir_hz: the worst secured trip
    -- before (the loop's simulator) and after (every check simulator); cost_delta: the
    -- hour's cost change, $.  loop_rounds.pinned_hours: the secure ones (NULL: no pinning).
    CREATE TABLE loop_pins (
        loop_key VARCHAR, hour INTEGER, status VARCHAR, start_nadir_hz DOUBLE,
        nadir_hz DOUBLE, cost_delta DOUBLE, iterations INTEGER, simulations INTEGER,
        commitment TINYINT[], dispatch_mw DOUBLE[], wind_mw DOUBLE[],
        PRIMARY KEY (loop_key, hour));
    ALTER TABLE loop_rounds ADD COLUMN pinned_hours INTEGER;
    """),
    ("0009_security_costs", """
    -- `fscuc security-cost STUDY.toml`: what frequency security costs at least on the
    -- study's day by one simulator (fscuc/security_cost.py).  bound: the day MILP's lower
    -- bound of the cheapest secure day ($; a search of each hour, not a proof);
    -- baseline: the day's UC without a frequency constraint; extra_frac = bound / baseline - 1.
    -- other_hours: hours whose bound solution took "any other commitment" (slack capped).
    CREATE TABLE security_costs (
        cost_key VARCHAR PRIMARY KEY, study_hash VARCHAR, simulator VARCHAR,
        simulator_version VARCHAR, simulator_params VARCHAR, backend VARCHAR,
        backend_version VARCHAR, criterion VARCHAR, tie_mw DOUBLE, target_hz DOUBLE,
        options VARCHAR, plugin_versions MAP(VARCHAR, VARCHAR), baseline DOUBLE,
        bound DOUBLE, extra_frac DOUBLE, day_status VARCHAR, rounds INTEGER,
        other_hours INTEGER[], wall_s DOUBLE, seed BIGINT,
        created_at TIMESTAMP DEFAULT current_timestamp);
    -- Per hour: its cheapest cost (any commitment, no frequency limit), the cheapest secure
    -- point found (commitment, dispatch, worst secured trip's nadir), the slack searched,
    -- commitments searched by simulation and of those found insecure, and the commitment of
    -- the bound's solution.
    CREATE TABLE security_cost_hours (
        cost_key VARCHAR, hour INTEGER, cheapest DOUBLE, cheapest_secure DOUBLE,
        slack DOUBLE, searched INTEGER, insecure INTEGER, n_secure INTEGER,
        commitment TINYINT[], dispatch_mw DOUBLE[], nadir_hz DOUBLE,
        bound_commitment TINYINT[], wall_s DOUBLE, PRIMARY KEY (cost_key, hour));
    """),
]

LATEST = len(MIGRATIONS)

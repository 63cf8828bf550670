//! Random case files and random values never make the loader panic, and
//! every rejection names a key or a line.

use dilatant::case::Case;
use proptest::prelude::*;

/// Dotted keys of the case schema (and a few near-misses).
const KEYS: &[&str] = &[
    "name",
    "closures",
    "physics.slope_deg",
    "physics.gravity",
    "physics.rho_s",
    "physics.rho_f",
    "physics.nu_f",
    "physics.d",
    "physics.permeability_factor",
    "physics.nu_max",
    "physics.lambda_r",
    "physics.p_min",
    "physics.strain_rate",
    "rheology.preset",
    "rheology.mu_s",
    "rheology.delta_mu",
    "rheology.i0",
    "rheology.phi_c",
    "dilatancy.enabled",
    "dilatancy.k1",
    "dilatancy.k2",
    "dilatancy.delta_clip",
    "dilatancy.phi_pl_min",
    "dilatancy.phi_pl_max",
    "contact.e_modulus",
    "contact.phi_rcp",
    "bed.phi0",
    "bed.phi_pl0",
    "bed.grain_volume",
    "bed.init",
    "bed.settle_time",
    "bed.settle_tolerance",
    "bed.phi_top",
    "mesh.cells_y",
    "mesh.height",
    "mesh.grading",
    "time.end",
    "time.profiles",
    "time.sample_interval",
    "time.checkpoint_interval",
    "solver.tolerance",
    "solver.dt_max",
    "solver.dt_initial",
    "solver.dt_min",
    "solver.newton_max_iter",
    "solver.newton_fraction",
    "solver.reuse_clear_fluid",
    "physics",
    "bed",
    "physics.slope",
    "mesh.cells",
    "nonsense.key",
];

fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<i64>().prop_map(|v| v.to_string()),
        any::<f64>().prop_map(|v| format!("{v:e}")),
        (-1.0f64..2.0).prop_map(|v| v.to_string()),
        (0u32..2000).prop_map(|v| v.to_string()),
        (0.999f64..1.001).prop_map(|v| v.to_string()),
        (1u32..200_000).prop_map(|v| v.to_string()),
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just("true".to_string()),
        Just("\"paper\"".to_string()),
        Just("\"settle\"".to_string()),
        Just("[1.0, -2.0, 1e300]".to_string()),
        Just("{ a = 1 }".to_string()),
        Just("[]".to_string()),
        "[a-z]{0,8}".prop_map(|s| s),
    ]
}

proptest! {
    // A fixed seed: the same inputs on every run (CI must not be flaky);
    // change the seed to explore further.
    #![proptest_config(ProptestConfig {
        cases: 400,
        rng_seed: proptest::test_runner::RngSeed::Fixed(20261213),
        failure_persistence: None,
        .. ProptestConfig::default()
    })]

    #[test]
    fn random_overrides_never_panic(sets in prop::collection::vec(
        (prop::sample::select(KEYS), value()), 0..6)
    ) {
        let sets: Vec<String> = sets.iter().map(|(k, v)| format!("{k}={v}")).collect();
        if let Err(e) = Case::parse("", "fuzz.toml", "fuzz", &sets) {
            for err in &e.0 {
                prop_assert!(err.key.is_some() || err.line.is_some() || err.origin == "--set",
                    "unplaced error: {err}");
                prop_assert!(!err.message.is_empty());
            }
        }
    }

    #[test]
    fn random_files_never_panic(lines in prop::collection::vec(
        (prop::sample::select(KEYS), value()), 0..8)
    ) {
        // Write each dotted key once, under its table header, as a user would.
        let mut top = std::collections::BTreeMap::new();
        let mut tables: std::collections::BTreeMap<&str, std::collections::BTreeMap<&str, &str>> =
            Default::default();
        for (k, v) in &lines {
            match k.split_once('.') {
                Some((t, key)) => {
                    tables.entry(t).or_default().insert(key, v.as_str());
                }
                None => {
                    top.insert(*k, v.as_str());
                }
            }
        }
        let mut text = String::new();
        for (k, v) in &top {
            if !tables.contains_key(k) {
                text.push_str(&format!("{k} = {v}\n"));
            }
        }
        for (t, keys) in &tables {
            text.push_str(&format!("[{t}]\n"));
            for (k, v) in keys {
                text.push_str(&format!("{k} = {v}\n"));
            }
        }
        match Case::parse(&text, "fuzz.toml", "fuzz", &[]) {
            Ok(case) => prop_assert!(case.validate().is_empty()),
            Err(e) => prop_assert!(!e.0.is_empty()),
        }
    }

    #[test]
    fn random_text_never_panics(text in "[\\[\\]a-z_.=\"0-9 \\n\\-+e{},#']{0,200}") {
        let _ = Case::parse(&text, "fuzz.toml", "fuzz", &[]);
    }
}

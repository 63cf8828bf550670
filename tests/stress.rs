//! Every case the validation accepts runs to its end: a seeded random
//! sample of short runs over the whole accepted space (both closure sets
//! and presets, slope 0–40°, φ0 or φ_pl,0, K1, K2, the permeability factor,
//! ν_max, the strain-rate norm, the δ clip, material constants, static and
//! settled starts, graded meshes), each checked for the invariants of
//! `dilatant::sampling::stress_run`. The long sweep (300 runs of 600 s on
//! the default mesh) is `cargo run --release --example stress`.

use dilatant::sampling::{Rng, Scope, StressFailure, parallel_map, random_case, stress_run};

/// Accepted cases in the sample.
const RUNS: usize = 60;

#[test]
fn sixty_random_accepted_cases_finish_and_keep_the_invariants() {
    let mut rng = Rng::new(20261217);
    // Draw until RUNS cases are accepted (an unreachable φ0 is rejected up
    // front, with its reason, and does not count).
    let mut cases = Vec::new();
    let mut rejected = 0;
    while cases.len() < RUNS {
        let sets = random_case(&mut rng, Scope::QUICK);
        let case = dilatant::case::Case::parse("", "stress", "stress", &sets);
        let reachable = case.map(|c| {
            dilatant::simulation::Simulation::new(c)
                .plastic_fraction()
                .is_ok()
        });
        if reachable == Ok(true) {
            cases.push(sets);
        } else {
            rejected += 1;
        }
    }
    assert!(
        rejected < RUNS / 3,
        "{rejected} of the drawn cases were rejected"
    );
    let failures: Vec<String> = parallel_map(&cases, 2, |k, sets| match stress_run(sets) {
        Ok(_) => None,
        Err(StressFailure::Rejected(m)) | Err(StressFailure::Failed(m)) => {
            Some(format!("case {k}: {m}\n  {}", sets.join(" ")))
        }
    })
    .into_iter()
    .flatten()
    .collect();
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// The printed closures with a fast shear-pressure relaxation on the
/// densest bed (the grid of docs/NUMERICS.md §6 item 7): with the printed
/// p_∞ cut at a gap of 1e-3 every one of these failed within 3 s.
#[test]
fn printed_closures_run_a_dense_bed_with_fast_shear_pressure_relaxation() {
    for preset in ["montella2021", "chevremont2019"] {
        for k2 in ["5", "10"] {
            let sets: Vec<String> = [
                "closures=paper".to_string(),
                format!("rheology.preset={preset}"),
                format!("dilatancy.k2={k2}"),
                "bed.phi0=0.592".into(),
                "mesh.cells_y=125".into(),
                "time.end=60".into(),
                "time.profiles=[]".into(),
            ]
            .into();
            if let Err(e) = stress_run(&sets) {
                panic!("{preset}, K2 = {k2}: {e:?}");
            }
        }
    }
}

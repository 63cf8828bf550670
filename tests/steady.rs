//! Uniform steady flow against the closed form of docs/MODEL.md §8.
//!
//! The bed starts at rest with the closed-form steady packing φ_∞(I_v) as
//! its φ0 (its plastic fraction found by the solver), is tilted, and runs
//! until its surface velocity no longer changes (dilatancy, shear-induced
//! pressure and all). Near yield u_surf is 8–15× more sensitive than the
//! stress ratio, so 1% in u_surf checks the stresses to ~0.1%.
//!
//! The reference is the steady flow of `dilatant::steady` in this column:
//! the closed form of docs/MODEL.md §8 (φ = φ_∞ at every depth) integrated with
//! the two things the closed form leaves out: the Couette stress of the
//! clear fluid between the bed and the no-slip top wall (docs/MODEL.md §5),
//! η_f u_surf/(h1 - h) ≈ 0.002–0.03 Pa, which lowers u_surf by 0.25–1.5 %
//! (it is what kept the Chèvremont flows 1–1.5 % below the closed form),
//! and φ_pl pinned on its clip where that binds (Chèvremont rheology,
//! SedFoam closures, ≥ 27°: the dilated lower layer would need
//! φ_pl < 0.48; a further -1.4 % at 28°). The tests print both numbers;
//! `cargo run --release --example steady_reference` tabulates them.
//!
//! All eight combinations (both closure sets, both rheology presets, 25°
//! and 28°) and the Chèvremont rheology at 24° run in the default tests,
//! one test each. Against the bare closed form, both presets with both
//! closure sets are within 1 % on two slopes (present: 25°, 28°;
//! Chèvremont: 24°, 25°); the Chèvremont 28° flows are not, for the
//! reasons above, and match the column reference.

use dilatant::case::Case;
use dilatant::simulation::{Silent, Simulation};
use dilatant::steady::{steady_flow, steady_state};

/// The case of one combination (closures, rheology preset, slope).
fn sets(closures: &str, preset: &str, slope: f64) -> Vec<String> {
    vec![
        format!("closures={closures}"),
        format!("rheology.preset={preset}"),
        format!("physics.slope_deg={slope}"),
    ]
}

/// Runs to `t_end`; asserts that u_surf changed by < 0.2 % over the last
/// 200 s and is within 1 % of the reference.
fn check(closures: &str, preset: &str, slope: f64, t_end: f64) {
    let base = sets(closures, preset, slope);
    let probe = Simulation::new(Case::parse("", "steady", "steady", &base).unwrap());
    let (c, height) = (&probe.closures, probe.case.mesh.height);
    let closed = steady_state(c, slope, 9.81, 3.05e-3).expect("above yield");
    let reference = steady_flow(c, slope, 9.81, 3.05e-3, Some(height), 2000).expect("above yield");
    let mut all = base;
    all.extend([
        // φ0 of the start is defined with φ_top (eq. 2.19): below the
        // steady packing, which may be below the default 0.55.
        format!("bed.phi_top={}", 0.5 * closed.phi),
        // The steady packing may be below the loosest static bed (φ_pl,0 at
        // its lower clip): start a little denser and let it dilate.
        format!("bed.phi0={}", closed.phi.max(0.545)),
        format!("time.end={t_end}"),
    ]);
    let sim = Simulation::new(Case::parse("", "steady", "steady", &all).unwrap());
    let out = sim.run(&mut Silent).unwrap();
    assert!(out.stopped.is_none(), "{:?}", out.stopped);
    let last = out.samples.last().unwrap();
    let before = out
        .samples
        .iter()
        .rev()
        .find(|s| s.t <= t_end - 200.0)
        .unwrap();
    let u = last.u_surf.expect("a bed surface");
    let name = format!("{closures}/{preset}/{slope}°");
    let drift = (u - before.u_surf.expect("a bed surface")).abs() / u;
    let error = (u - reference.u_surf) / reference.u_surf;
    println!(
        "{name}: u_surf {u:.6e}, reference {:.6e} ({:+.2} %, clip binds on {:.0} % of the load), \
         closed form {:.6e} ({:+.2} %), drift {drift:.1e} over 200 s",
        reference.u_surf,
        100.0 * error,
        100.0 * reference.clipped_fraction,
        closed.u_surf,
        100.0 * (u / closed.u_surf - 1.0)
    );
    assert!(
        drift < 2e-3,
        "{name}: not steady, u_surf changed by {drift:.1e} over 200 s"
    );
    assert!(
        error.abs() < 0.01,
        "{name}: u_surf {u:.6e} vs reference {:.6e} ({:+.2}%)",
        reference.u_surf,
        100.0 * error
    );
}

#[test]
fn steady_flow_matches_the_closed_form_sedfoam_present_rheology() {
    check("sedfoam", "montella2021", 25.0, 1500.0);
}

#[test]
fn steady_flow_matches_the_closed_form_paper_closures() {
    check("paper", "montella2021", 25.0, 1500.0);
}

/// One test per remaining combination (they run in parallel and can be
/// named one at a time). Measured (250 cells, against the column
/// reference): sedfoam/present/28° +0.36 %, sedfoam/Chèvremont/25° +0.32 %,
/// sedfoam/Chèvremont/28° +0.25 % (the clip binds on 45 % of the load;
/// -2.66 % from the closed form), paper/present/28° +0.36 %,
/// paper/Chèvremont/25° +0.29 %, paper/Chèvremont/28° +0.20 % (+0.05 % on
/// 500 cells, +0.65 % on 125: the discrete flow converges to the
/// reference); sedfoam/Chèvremont/24° +0.41 % (-0.33 % from the closed
/// form), paper/Chèvremont/24° +0.37 % (-0.53 %). All take ~1 min on two
/// threads. The paper closures approach their steady state algebraically,
/// not exponentially: with
/// (2.15) p_∞(φ_∞) = P exactly, the contact pressure must vanish, and
/// p_c ∝ (φ - φ_pl)³ restores ever more weakly; their Chèvremont flows
/// run 3000 s.
macro_rules! combination {
    ($name:ident, $closures:expr, $preset:expr, $slope:expr, $t_end:expr) => {
        #[test]
        fn $name() {
            check($closures, $preset, $slope, $t_end);
        }
    };
}

combination!(sedfoam_present_28, "sedfoam", "montella2021", 28.0, 1500.0);
combination!(
    sedfoam_chevremont_25,
    "sedfoam",
    "chevremont2019",
    25.0,
    1500.0
);
combination!(
    sedfoam_chevremont_28,
    "sedfoam",
    "chevremont2019",
    28.0,
    1500.0
);
combination!(paper_present_28, "paper", "montella2021", 28.0, 1500.0);
combination!(paper_chevremont_25, "paper", "chevremont2019", 25.0, 3000.0);
combination!(paper_chevremont_28, "paper", "chevremont2019", 28.0, 3000.0);
// A third slope for the Chèvremont rheology, where the bare closed form is
// also within 1 % (no clip binds and the wall stress is < 1 %).
combination!(
    sedfoam_chevremont_24,
    "sedfoam",
    "chevremont2019",
    24.0,
    1500.0
);
combination!(paper_chevremont_24, "paper", "chevremont2019", 24.0, 3000.0);

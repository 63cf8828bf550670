//! The diagnostics hold for every bed: a surface that always exists, a
//! surface velocity that is the bed's, depth averages the surface cell
//! cannot dominate (docs/MODEL.md §7, docs/OUTPUTS.md).

mod common;
use common::run;
use dilatant::diagnostics::Sample;
use dilatant::simulation::Outcome;

/// The largest u^s_x among the cells of the final profile with φ at least
/// half the column's largest φ (the bed).
fn bed_velocity(out: &Outcome) -> f64 {
    let p = &out.final_profile;
    let phi_max = p.phi.iter().copied().fold(0.0, f64::max);
    p.phi
        .iter()
        .zip(&p.us_x)
        .filter(|(phi, _)| **phi >= 0.5 * phi_max)
        .filter_map(|(_, u)| *u)
        .fold(0.0, f64::max)
}

/// Beds that dilate below φ_top = 0.55 everywhere: the paper's surface
/// disappears (and says so), the primary one does not, and the flow
/// reaches the steady state of the column.
#[test]
fn dilated_beds_keep_a_surface_and_reach_their_steady_velocity() {
    for sets in [
        &["physics.slope_deg=40", "time.profiles=[]"][..],
        &[
            "rheology.preset=chevremont2019",
            "physics.slope_deg=30",
            "time.profiles=[]",
        ][..],
    ] {
        let (sim, out) = run(sets);
        let h_min = out
            .samples
            .iter()
            .map(|s| s.h_bed.unwrap_or(0.0))
            .fold(f64::INFINITY, f64::min);
        assert!(h_min > 4e-3, "{sets:?}: h_bed down to {h_min}");
        assert!(
            out.samples.iter().any(|s| s.h_bed_paper.is_none()),
            "{sets:?}: the bed did not dilate below φ_top (not the case this tests)"
        );
        assert!(
            out.warnings.iter().any(|w| w.contains("h_bed_paper")),
            "{sets:?}: no warning in {:?}",
            out.warnings
        );
        let last = out.samples.last().unwrap();
        let u = last.u_surf.unwrap();
        let bed = bed_velocity(&out);
        assert!(
            (u - bed).abs() <= 0.05 * bed,
            "{sets:?}: u_surf {u} against the bed's {bed}"
        );
        let steady = sim.steady_column_flow().expect("above yield").u_surf;
        assert!(
            (u / steady - 1.0).abs() < 0.01,
            "{sets:?}: u_surf {u} against the steady {steady}"
        );
    }
}

/// A dense bed dilating at 25°: its surface rises continuously (sub-cell),
/// M / h_bed is the mean φ below it, and the bulk viscous number is the
/// bed's, not the nearly unloaded surface cell's.
#[test]
fn the_surface_of_a_dilating_bed_moves_smoothly_and_holds_the_grains() {
    let (sim, out) = run(&["bed.phi0=0.592", "time.profiles=[]"]);
    let cell = sim.case.mesh.height / sim.case.mesh.cells_y as f64;
    let h = |s: &Sample| s.h_bed.unwrap();
    let jump = out
        .samples
        .windows(2)
        .map(|w| (h(&w[1]) - h(&w[0])).abs())
        .fold(0.0, f64::max);
    assert!(jump < 0.1 * cell, "h_bed jumps by {} cells", jump / cell);
    let (first, last) = (&out.samples[0], out.samples.last().unwrap());
    // It dilates: the surface rises by a fraction of a cell.
    assert!(
        h(last) - h(first) > 0.5 * cell,
        "h_bed {} -> {}",
        h(first),
        h(last)
    );
    let distinct = {
        let mut v: Vec<u64> = out.samples.iter().map(|s| h(s).to_bits()).collect();
        v.dedup();
        v.len()
    };
    assert!(distinct > 1000, "h_bed takes only {distinct} values");
    let m = sim.case.bed.grain_volume;
    for s in &out.samples {
        let phi = s.phi_mean.unwrap();
        assert!(
            (m / h(s) / phi - 1.0).abs() < 0.01,
            "t = {}: M/h_bed {} against phi_mean {phi}",
            s.t,
            m / h(s)
        );
    }
    // The steady I_v of this bed is ~3e-4; the surface cell's I_v ~ 1.
    let iv = last.iv_mean.unwrap();
    assert!(iv > 1e-4 && iv < 1e-3, "iv_mean {iv}");
    // The three surface velocities agree in a dense bed.
    let u = last.u_surf.unwrap();
    for other in [last.u_surf_paper.unwrap(), last.u_surf_sedfoam.unwrap()] {
        assert!((other / u - 1.0).abs() < 0.03, "{other} against {u}");
    }
}

/// Output times do not change the trajectory: the same run with other
/// sample and profile times takes the same steps and ends in the same
/// state, bit for bit.
#[test]
fn output_times_do_not_change_the_trajectory() {
    let a = run(&[
        "bed.phi0=0.562",
        "time.end=20",
        "time.sample_interval=0.05",
        "time.profiles=[1.234, 5.0]",
    ])
    .1;
    let b = run(&[
        "bed.phi0=0.562",
        "time.end=20",
        "time.sample_interval=0.7",
        "time.profiles=[]",
    ])
    .1;
    assert_eq!(a.stats.counters(), b.stats.counters());
    assert_eq!(a.final_state, b.final_state);
    // Rows at exact decimal multiples of the interval, and t = 0.
    let times: Vec<f64> = b.samples.iter().map(|s| s.t).collect();
    assert_eq!(times[..4], [0.0, 0.7, 1.4, 2.1]);
    assert_eq!(*times.last().unwrap(), 20.0);
    assert_eq!(a.profiles[0].t, 0.0);
    assert_eq!(a.profiles[1].t, 1.234);
}

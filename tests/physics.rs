//! Physics checks of docs/MODEL.md §8–9 through the public driver.

mod common;
use common::run;
use dilatant::case::Case;
use dilatant::closures::Closures;
use dilatant::mesh::Grid;
use dilatant::numerics::Numerics;
use dilatant::simulation::{Outcome, Simulation};
use dilatant::solver::discretisation::Discretisation;
use dilatant::solver::layout::{Layout, P_SS, PHI, PHI_PL, UF, US, VS};
use dilatant::solver::stepper::Stepper;

/// Unknown `var` of every cell row of the final state (the raw solver
/// state: also in cells without grains, which the profiles leave empty).
fn raw(sim: &Simulation, out: &Outcome, var: usize) -> Vec<f64> {
    let l = Layout::new(&sim.grid);
    (0..l.ny)
        .map(|j| out.final_state[l.idx(0, j, var)])
        .collect()
}

#[test]
fn static_bed_stays_at_rest_in_hydrostatic_balance() {
    let (sim, out) = run(&["physics.slope_deg=0", "time.end=20", "bed.phi0=0.58"]);
    let p = &out.final_profile;
    let solid = p.us_x.iter().chain(&p.us_y).flatten();
    let umax = solid.chain(&p.uf_x).chain(&p.uf_y);
    let umax = umax.map(|v| v.abs()).fold(0.0, f64::max);
    let pmax = p.p.iter().map(|v| v.abs()).fold(0.0, f64::max);
    assert!(umax < 1e-14, "velocity {umax:e} m/s");
    assert!(pmax < 1e-9, "pore pressure {pmax:e} Pa");
    // dP/dy = -Δρ |g| φ between the centres of cells carrying > 1 Pa.
    let c = &sim.closures;
    let rho_g = c.material.delta_rho() * sim.case.physics.gravity;
    let mut checked = 0;
    // Below the surface layer (where a partly filled cell rests its whole
    // weight on the face below it).
    for j in 0..p.y.len() - 2 {
        if p.p_particle[j + 2] < 1.0 {
            break;
        }
        let dy = p.y[j + 1] - p.y[j];
        let slope = (p.p_particle[j + 1] - p.p_particle[j]) / dy;
        let expected = -rho_g * 0.5 * (p.phi[j] + p.phi[j + 1]);
        // The face weight is first-order (docs/NUMERICS.md §3): the error is
        // bounded by half the jump of φ across the face.
        let bound = rho_g * (0.5 * (p.phi[j] - p.phi[j + 1]).abs() + 1e-12);
        assert!(
            (slope - expected).abs() <= bound,
            "cell {j}: dP/dy {slope} vs {expected}"
        );
        checked += 1;
    }
    assert!(checked > 30, "only {checked} faces in the bed");
}

/// Over a whole figure-2 run (600 s after the tilt, dense and loose, both
/// closure sets) the grain volume stays within 1e-12 relative at every
/// sample (125 cells, so that the four runs take a few seconds).
#[test]
fn grain_volume_is_conserved_over_full_runs() {
    for closures in ["closures=sedfoam", "closures=paper"] {
        for phi0 in ["bed.phi0=0.562", "bed.phi0=0.592"] {
            let (_, out) = run(&[phi0, closures, "mesh.cells_y=125", "time.profiles=[]"]);
            assert_eq!(out.samples.last().unwrap().t, 600.0);
            let m0 = out.grain_volume_initial;
            let drift = out
                .samples
                .iter()
                .map(|s| ((s.grain_volume - m0) / m0).abs());
            let worst = drift.fold(0.0, f64::max);
            assert!(
                worst < 1e-12,
                "{phi0} {closures}: grain volume drifts by {worst:e}"
            );
            assert!(((out.grain_volume_final - m0) / m0).abs() < 1e-12);
        }
    }
}

#[test]
fn grain_volume_is_conserved_and_pressure_signs_follow_the_packing() {
    // Loose: immediate surge, positive basal pore pressure, overshoot.
    let (_, out) = run(&["bed.phi0=0.562", "time.end=60"]);
    let m0 = out.grain_volume_initial;
    for s in &out.samples {
        assert!(
            ((s.grain_volume - m0) / m0).abs() < 1e-12,
            "t = {}: grain volume {} vs {m0}",
            s.t,
            s.grain_volume
        );
    }
    let v = out.scales.velocity;
    let u = |s: &dilatant::diagnostics::Sample| s.u_surf.expect("a bed surface");
    let peak = out.samples.iter().map(u).fold(0.0, f64::max);
    let last = out.samples.last().unwrap();
    let p_max = out
        .samples
        .iter()
        .map(|s| s.p_bottom)
        .fold(f64::MIN, f64::max);
    assert!(p_max > 1.0, "loose bed: basal p max {p_max} Pa");
    assert!(peak / v > 0.02, "loose bed: v* peak {}", peak / v);
    let t_peak = out.samples.iter().find(|s| u(s) == peak).unwrap().t;
    assert!(
        t_peak < 30.0,
        "loose bed: peak at {t_peak} s is not a surge"
    );
    assert!(
        peak > 1.15 * u(last),
        "no overshoot: peak {peak}, at 60 s {}",
        u(last)
    );

    // Dense: negative basal pore pressure and slow creep.
    let (_, out) = run(&["bed.phi0=0.592", "time.end=20"]);
    for s in out.samples.iter().skip(1) {
        assert!(
            s.p_bottom < -1.0,
            "dense bed: p_bottom {} at t = {}",
            s.p_bottom,
            s.t
        );
        assert!(u(s) / v < 0.003, "dense bed moves: {s:?}");
    }
    let m0 = out.grain_volume_initial;
    assert!(((out.grain_volume_final - m0) / m0).abs() < 1e-12);
}

#[test]
fn settling_and_static_initialisations_give_the_same_bed() {
    let sets = ["bed.phi_pl0=0.575", "time.end=1e-6", "mesh.cells_y=125"];
    let (_, stat) = run(&sets);
    let mut settle = sets.to_vec();
    settle.push("bed.init=settle");
    let (sim, settled) = run(&settle);
    let (a, b) = (&stat.initial, &settled.initial);
    let cell = sim.case.mesh.height / 125.0;
    let (phi0_a, phi0_b) = (a.phi0.unwrap(), b.phi0.unwrap());
    assert!((phi0_a - phi0_b).abs() < 2e-3, "phi0 {phi0_a} vs {phi0_b}");
    let (h0_a, h0_b) = (a.h0.unwrap(), b.h0.unwrap());
    assert!((h0_a - h0_b).abs() <= 1.01 * cell, "h0 {h0_a} vs {h0_b}");
    // The sub-cell bed surface agrees within a fraction of a cell.
    let (h_a, h_b) = (a.h_bed.unwrap(), b.h_bed.unwrap());
    assert!((h_a - h_b).abs() <= 0.3 * cell, "h_bed {h_a} vs {h_b}");
    // Below the surface cells the profiles agree closely.
    let (pa, pb) = (&stat.profiles[0], &settled.profiles[0]);
    let top = pa.phi.iter().rposition(|&p| p > 0.55).unwrap();
    for j in 0..top.saturating_sub(2) {
        assert!(
            (pa.phi[j] - pb.phi[j]).abs() < 2e-3,
            "cell {j}: {} vs {}",
            pa.phi[j],
            pb.phi[j]
        );
    }
}

/// A uniform suspension at rest between the walls with a sine velocity
/// profile, no gravity: the shear decays by (effective) viscous diffusion.
fn decaying_shear(ny: usize, dt: f64) -> (Stepper, f64) {
    let grid = Grid::column(ny, 0.03, 1.0, 3e-4);
    let c = Closures::montella2021();
    let disc = Discretisation::new(grid.clone(), c, [0.0, 0.0], false, &Numerics::default());
    let l = disc.layout;
    let mut x = vec![0.0; l.len()];
    for j in 0..l.ny {
        let y = grid.y.centre(j) / 0.03;
        x[l.idx(0, j, PHI)] = 0.3;
        x[l.idx(0, j, PHI_PL)] = 0.55;
        x[l.idx(0, j, US)] = 1e-3 * (std::f64::consts::PI * y).sin();
        x[l.idx(0, j, UF)] = 1e-3 * (std::f64::consts::PI * y).sin();
    }
    let opts = Numerics {
        tolerance: 0.1,
        dt_initial: dt,
        dt_max: dt,
        ..Numerics::default()
    };
    (Stepper::new(disc, opts, 0.0, x), dt)
}

#[test]
fn time_stepping_converges_at_second_order() {
    let t_end = 2.0;
    let u_mid = |dt: f64| {
        let (mut s, dt) = decaying_shear(40, dt);
        let n = (t_end / dt).round() as usize;
        for _ in 0..n {
            s.step(dt).expect("step");
        }
        assert_eq!(s.stats.steps, n, "steps were not fixed at {dt}");
        assert!((s.t - t_end).abs() < 1e-12);
        let l = s.disc.layout;
        s.x[l.idx(0, 20, UF)]
    };
    let u: Vec<f64> = [0.2, 0.1, 0.05, 0.025]
        .iter()
        .map(|&dt| u_mid(dt))
        .collect();
    let orders: Vec<f64> = (0..2)
        .map(|k| ((u[k] - u[k + 1]) / (u[k + 1] - u[k + 2])).abs().log2())
        .collect();
    assert!(u[3] < 0.9e-3, "the shear did not decay: {u:?}");
    eprintln!("observed orders {orders:?}");
    for o in &orders {
        assert!((1.8..2.3).contains(o), "observed orders {orders:?} ({u:?})");
    }
}

#[test]
fn grid_refinement_converges_at_second_order() {
    // The same decaying shear on 10..80 cells, with steps small enough that
    // the time error is negligible; the velocity at mid-height (mean of the
    // two cells around it) against the next finer grid.
    let t_end = 0.5;
    let dt = 0.005;
    let u_mid = |ny: usize| {
        let (mut s, _) = decaying_shear(ny, dt);
        for _ in 0..(t_end / dt).round() as usize {
            s.step(dt).expect("step");
        }
        let l = s.disc.layout;
        0.5 * (s.x[l.idx(0, ny / 2 - 1, UF)] + s.x[l.idx(0, ny / 2, UF)])
    };
    let u: Vec<f64> = [10, 20, 40, 80].iter().map(|&n| u_mid(n)).collect();
    let orders: Vec<f64> = (0..2)
        .map(|k| ((u[k] - u[k + 1]) / (u[k + 1] - u[k + 2])).abs().log2())
        .collect();
    eprintln!("observed orders {orders:?}");
    for o in &orders {
        assert!((1.8..2.3).contains(o), "observed orders {orders:?} ({u:?})");
    }
}

#[test]
fn drag_relaxation_is_stable_and_exact_at_large_steps() {
    // A uniform suspension (no contacts) with a slip, no gravity: drag
    // relaxes the slip on τ ≈ 5 µs; steps of 1 ms ≫ τ must give the mixture
    // velocity, without overshoot, conserving the mixture momentum.
    // A tall column (3 m): the momentum the no-slip walls take out
    // diffuses (through the regularised solid viscosity at P_min) only a few
    // cells in 10 ms and the middle cell sees none of it.
    let grid = Grid::column(60, 3.0, 1.0, 3e-4);
    let c = Closures::montella2021();
    let disc = Discretisation::new(grid, c.clone(), [0.0, 0.0], false, &Numerics::default());
    let l = disc.layout;
    let (phi, us0) = (0.3, 1e-3);
    let mut x = vec![0.0; l.len()];
    for j in 0..l.ny {
        x[l.idx(0, j, PHI)] = phi;
        x[l.idx(0, j, PHI_PL)] = 0.55;
        x[l.idx(0, j, US)] = us0;
        x[l.idx(0, j, P_SS)] = 0.0;
    }
    let opts = Numerics {
        tolerance: 0.1,
        dt_initial: 1e-3,
        dt_max: 1e-3,
        ..Numerics::default()
    };
    let mut s = Stepper::new(disc, opts, 0.0, x);
    let (ms, mf) = (phi * c.material.rho_s, (1.0 - phi) * c.material.rho_f);
    let mixture = ms * us0 / (ms + mf);
    let mid = l.ny / 2;
    // BDF2 is L-stable but not monotone: a stiff mode left by the first
    // (backward Euler) step of size h k ≫ 1 returns with the factor
    // -1/(3 + 2 h k), a sub-percent, decaying undershoot.
    let mut slip_prev = us0;
    for n in 0..10 {
        s.step(1.0).expect("step");
        let (us, uf) = (s.x[l.idx(0, mid, US)], s.x[l.idx(0, mid, UF)]);
        let slip = us - uf;
        assert!(
            slip.abs() < 0.01 * us0,
            "step {n}: slip {slip:e} after {slip_prev:e}"
        );
        slip_prev = slip;
        let momentum = ms * us + mf * uf;
        assert!(
            ((momentum - ms * us0) / (ms * us0)).abs() < 1e-12,
            "mixture momentum {momentum} vs {}",
            ms * us0
        );
    }
    let (us, uf) = (s.x[l.idx(0, mid, US)], s.x[l.idx(0, mid, UF)]);
    // The slip is gone (below 1e-9 of its start); the mixture velocity drifts at
    // the 1e-9 level (momentum leaves through the no-slip walls of the
    // column, and the linear solves are iterative).
    assert!((us - uf).abs() < 1e-9 * us0, "slip {}", us - uf);
    assert!(
        ((us - mixture) / mixture).abs() < 1e-8,
        "us {us} vs {mixture}"
    );
    assert_eq!(s.stats.rejected_newton, 0);
    assert!(s.t > 5e-3, "steps of ~1 ms expected, reached t = {}", s.t);
}

#[test]
fn runs_are_bit_identical() {
    let a = run(&["bed.phi0=0.562", "time.end=2", "mesh.cells_y=125"]).1;
    let b = run(&["bed.phi0=0.562", "time.end=2", "mesh.cells_y=125"]).1;
    assert_eq!(
        dilatant::output::timeseries_csv(&a.samples),
        dilatant::output::timeseries_csv(&b.samples)
    );
    assert_eq!(
        dilatant::output::profiles_csv(&a.profiles),
        dilatant::output::profiles_csv(&b.profiles)
    );
}

/// Empty cells may hold φ ~ -1e-9 (round-off of the upwind fluxes). Their
/// solid phase must stay regular after the tilt: with φ < 0 counted as a
/// (negative) solid mass, a bed settled at a loose tolerance made the ghost
/// solid velocity run away to 1e6 m/s and the step collapse at t = 1e-4 s.
#[test]
fn empty_cells_stay_regular_after_a_loosely_settled_tilt() {
    let (sim, out) = run(&[
        "bed.phi0=0.592",
        "bed.init=settle",
        "bed.settle_time=30",
        "bed.settle_tolerance=1e-3",
        "mesh.cells_y=125",
        "time.end=0.5",
    ]);
    let us = raw(&sim, &out, US).into_iter().chain(raw(&sim, &out, VS));
    let umax = us.map(|v| v.abs()).fold(0.0, f64::max);
    assert!(umax < 0.1, "solid velocity {umax:e} m/s");
}

/// Negative round-off content above a settling suspension must not gather
/// at the top wall: counted with its sign in the weight it was buoyant,
/// rose with the fluid counter-flow, and the 250-cell settling at
/// tolerance 1e-3 stalled at t = 0.09 s on a cell stuck at φ = -1e-6.
/// With its magnitude as weight it settles and meets the positive ghost
/// content.
#[test]
fn negative_ghost_content_does_not_gather_at_the_top_wall() {
    let (_, out) = run(&[
        "bed.phi0=0.592",
        "bed.init=settle",
        "bed.settle_time=20",
        "bed.settle_tolerance=1e-3",
        "mesh.cells_y=250",
        "time.end=0.01",
        "time.profiles=[0.0]",
    ]);
    let settled = &out.profiles[0];
    let top = settled.phi.len() - 10;
    let worst = settled.phi[top..].iter().copied().fold(0.0, f64::min);
    assert!(worst > -1e-7, "top cells hold φ down to {worst:e}");
}

/// Shear-induced pressure carried out of the bed surface into the ghost
/// suspension above a dense bed must not drive a jet of ghost grains.
/// With the dry-cell relaxation on 1 ms the advection out of the finer
/// surface cells of a 500-cell mesh outruns it, p_ss gathers at φ ~ 1e-5,
/// pushes the ghost grains up at 0.36 m/s, and the step collapses at
/// t = 0.35 s after the tilt. With 0.1 ms (`solver.dry_time`) the ghost
/// grains settle (|u^s_y| ~ 3e-7 m/s at t = 1 s). (With the dry range at
/// φ < 1e-3, cells just above it can still be lifted, at up to 1.4e-3 m/s
/// here: see the next test.)
#[test]
fn dense_start_on_a_fine_mesh_keeps_the_ghost_suspension_at_rest() {
    let (sim, out) = run(&[
        "bed.phi0=0.592",
        "mesh.cells_y=500",
        "time.end=1",
        "time.profiles=[]",
    ]);
    let p = &out.final_profile;
    let vmax = raw(&sim, &out, VS)
        .iter()
        .map(|v| v.abs())
        .fold(0.0, f64::max);
    assert!(vmax < 1e-2, "bed-normal solid velocity {vmax:e} m/s");
    let dry = p.phi.iter().zip(&p.p_shear).filter(|(phi, _)| **phi < 1e-3);
    let pss = dry.map(|(_, s)| s.abs()).fold(0.0, f64::max);
    assert!(pss < 1e-3, "shear-induced pressure {pss:e} Pa in dry cells");
}

/// Nor may it lift the dilute cells just above the bed surface. With the
/// dry range at φ < 1e-3 the surface cells of a 1000-cell mesh, at
/// φ ~ 2e-3, keep the p_ss advected into them (K2 φ ‖D‖ relaxes it on
/// minutes there), its gradient lifts them, and by t = 10 s a cloud at
/// φ ≈ 1.2e-3, just above the dry range, reaches 1.4 mm above the bed
/// (1.3e-6 m of grains, rising at 2.4e-4 m/s); resolving it takes 5566
/// steps instead of ~160. With φ < 2e-3 dry (`solver.dry_phi`) the
/// surface stays sharp.
#[test]
fn dense_start_on_a_finer_mesh_grows_no_cloud_above_the_bed() {
    let (sim, out) = run(&[
        "bed.phi0=0.592",
        "mesh.cells_y=1000",
        "time.end=10",
        "time.profiles=[]",
    ]);
    let p = &out.final_profile;
    let us_y = raw(&sim, &out, VS);
    // The bed surface: the highest cell at φ > 0.3; 0.3 mm (~2 d) above it
    // the column holds ghost grains only.
    let surface = p.phi.iter().rposition(|&phi| phi > 0.3).unwrap();
    let dy = p.y[1] - p.y[0];
    let above = surface + (3e-4 / dy).round() as usize;
    let volume: f64 = p.phi[above..].iter().map(|phi| phi.max(0.0) * dy).sum();
    assert!(volume < 1e-9, "{volume:e} m of grains 0.3 mm above the bed");
    let grains = p.phi[above..].iter().zip(&us_y[above..]);
    let rising = grains.filter(|(phi, _)| **phi > 1e-6).map(|(_, v)| *v);
    let rising = rising.fold(0.0, f64::max);
    assert!(rising < 1e-5, "grains rise at {rising:e} m/s above the bed");
    // And the run did not crawl through a resolved cloud.
    assert!(out.stats.steps < 1000, "{} steps", out.stats.steps);
}

/// Keeping the factors of the grain-free rows through an attempt's Newton
/// iterations (an inexact Newton step, exact where those rows are linear)
/// gives the same solution as re-factoring every row, to well within the
/// local-error tolerance (1e-4).
#[test]
fn kept_clear_fluid_factors_change_nothing_beyond_the_tolerance() {
    // SedFoam's closures (the kept rows' residual modelled as linear) and
    // the paper's (assembled: their drag is not linear in clear fluid).
    for closures in ["closures=sedfoam", "closures=paper"] {
        kept_factors_against_none(closures);
    }
}

fn kept_factors_against_none(closures: &str) {
    let base = [
        "bed.phi0=0.562",
        "time.end=20",
        "mesh.cells_y=125",
        closures,
    ];
    let with = |flag: &str| {
        let mut sets = base.to_vec();
        sets.push(flag);
        run(&sets).1
    };
    let (on, off) = (
        with("solver.reuse_clear_fluid=true"),
        with("solver.reuse_clear_fluid=false"),
    );
    assert!(on.stats.partial_jacobians > on.stats.jacobians / 2);
    assert_eq!(off.stats.partial_jacobians, 0);
    let peak = |o: &Outcome| {
        o.samples
            .iter()
            .filter_map(|s| s.u_surf)
            .fold(0.0, f64::max)
    };
    let p_max = |o: &Outcome| {
        o.samples
            .iter()
            .map(|s| s.p_bottom)
            .fold(f64::MIN, f64::max)
    };
    let last = |o: &Outcome| *o.samples.last().unwrap();
    for (what, a, b) in [
        ("u_surf peak", peak(&on), peak(&off)),
        ("p_bottom max", p_max(&on), p_max(&off)),
        (
            "u_surf at 20 s",
            last(&on).u_surf.unwrap(),
            last(&off).u_surf.unwrap(),
        ),
        ("p_bottom at 20 s", last(&on).p_bottom, last(&off).p_bottom),
    ] {
        let rel = ((a - b) / b).abs();
        eprintln!("{closures}, {what}: {a:e} vs {b:e} ({rel:.1e})");
        assert!(
            rel < 1e-3,
            "{closures}, {what}: {a:e} with kept factors, {b:e} without"
        );
    }
}

/// A checkpoint that cannot be written (a full disk) stops the run with an
/// I/O error, not a failed run or bad input.
#[test]
fn a_failed_write_stops_the_run_as_an_io_error() {
    struct FullDisk;
    impl dilatant::simulation::Observer for FullDisk {
        fn checkpoint(
            &mut self,
            _: &dilatant::simulation::Checkpoint,
        ) -> Result<(), dilatant::simulation::RunError> {
            Err(dilatant::simulation::RunError::Io(
                "No space left on device".into(),
            ))
        }
    }
    let sets = [
        "time.end=5",
        "time.checkpoint_interval=1",
        "mesh.cells_y=125",
    ];
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let sim = Simulation::new(Case::parse("", "test", "test", &sets).unwrap());
    match sim.run(&mut FullDisk) {
        Err(dilatant::simulation::RunError::Io(m)) => assert!(m.contains("No space")),
        other => panic!("expected an I/O error, got {:?}", other.map(|o| o.stopped)),
    }
}

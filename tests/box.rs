//! The general (2-D) path against the column and against exact states: a
//! periodic row of identical columns is the column, a closed box holding
//! only fluid or a horizontal settled bed stays at rest, and a tilted
//! closed box conserves its grains.

mod common;

use common::run;
use dilatant::case::Case;
use dilatant::linalg::{Method, SparseLu};
use dilatant::mesh::{Axis, Grid};
use dilatant::numerics::{AlongBedPressure, Linear, Numerics};
use dilatant::simulation::{Outcome, Simulation, tile_column};
use dilatant::solver::discretisation::{Bdf, Discretisation, Workspace};
use dilatant::solver::init::{state_from_rows, static_bed};
use dilatant::solver::layout::{Layout, NAMES, NV, P, PHI, PHI_PL, UF, US, VF, VS, WF, WS};
use dilatant::solver::lin::NoJacobian;
use dilatant::solver::stepper::{StepError, Stepper, StepperState};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// A case with `sets`, and its column's state at the tilt (static bed).
fn tilt_state(sets: &[&str]) -> (Simulation, Vec<f64>) {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let case = Case::parse("", "test", "test", &sets).expect("valid case");
    let sim = Simulation::new(case);
    let phi_pl0 = sim.plastic_fraction().expect("φ0 reachable");
    let column = &sim.settle_grid;
    let g = sim.case.physics.gravity;
    let rows = static_bed(column, &sim.closures, phi_pl0, sim.case.bed.grain_volume, g);
    let x = state_from_rows(&Layout::new(column), &rows, phi_pl0);
    (sim, x)
}

fn tilted(sim: &Simulation, grid: Grid, numerics: &Numerics) -> Discretisation {
    Discretisation::new(
        grid,
        sim.closures.clone(),
        sim.case.tilted_gravity(),
        true,
        numerics,
    )
}

fn grains(d: &Discretisation, x: &[f64]) -> f64 {
    let l = d.layout;
    let mut v = 0.0;
    for j in 0..l.ny {
        for i in 0..l.nx {
            v += x[l.idx(i, j, PHI)] * d.grid.volume(i, j);
        }
    }
    v
}

fn refs(v: &[String]) -> Vec<&str> {
    v.iter().map(|s| s.as_str()).collect()
}

/// The numeric time-series columns of a run's samples. Ī_v is left out: its
/// bed-surface cell takes up to a third of it, and there ‖D^s‖ reads the
/// particle velocity of the nearly empty cell above, which the solution
/// does not determine (it differs by 3× between the two paths at t = 0.5 s).
fn series(out: &Outcome) -> Vec<Vec<f64>> {
    let nan = f64::NAN;
    out.samples
        .iter()
        .map(|q| {
            vec![
                q.h_bed.unwrap_or(nan),
                q.u_surf.unwrap_or(nan),
                q.phi_mean.unwrap_or(nan),
                q.p_bottom,
                q.p_bottom_cell5,
                q.grain_volume,
            ]
        })
        .collect()
}

/// Three periodic columns of the same bed (the general path: x-fluxes,
/// x-stresses, corners, the sparse solver) give the column's time series
/// (the flat-x shortcut, the banded solver) within the time-step
/// tolerance, each series to 1e-3 of its largest magnitude (10 × the
/// tolerance), for both closure sets and a loose and a dense bed. Their
/// residuals and Jacobians agree to round-off on any x-uniform state
/// (tests/jacobian.rs); the trajectories part at round-off level and the
/// stiff bed surface amplifies it (docs/NUMERICS.md §10), so the adaptive
/// steps are not the same.
#[test]
fn a_periodic_row_of_columns_is_the_column() {
    for (closures, phi0) in [
        ("sedfoam", "0.592"),
        ("paper", "0.592"),
        ("sedfoam", "0.566"),
    ] {
        let base = [
            format!("closures={closures}"),
            format!("bed.phi0={phi0}"),
            "mesh.cells_y=60".to_string(),
            "time.end=5".to_string(),
            "time.sample_interval=0.25".to_string(),
            "time.profiles=[]".to_string(),
        ];
        let mut wide = base.to_vec();
        wide.push("mesh.cells_x=3".into());
        wide.push("mesh.length=9e-4".into());
        let (_, a) = run(&refs(&base));
        let (sim, b) = run(&refs(&wide));
        assert_eq!(sim.diagnosed_column(), 1);
        let (sa, sb) = (series(&a), series(&b));
        assert_eq!(sa.len(), sb.len());
        let mut worst = 0.0f64;
        for q in 0..sa[0].len() {
            let big = sa.iter().map(|r| r[q].abs()).fold(0.0, f64::max);
            assert!(big > 0.0, "{closures}: series {q} is zero");
            for (k, (ra, rb)) in sa.iter().zip(&sb).enumerate() {
                let d = (ra[q] - rb[q]).abs() / big;
                assert!(
                    d <= 1e-3,
                    "{closures}, φ0 = {phi0}: series {q} at row {k}: {} against the \
                     column's {} ({d:e} of its largest)",
                    rb[q],
                    ra[q]
                );
                worst = worst.max(d);
            }
        }
        // The row is solved by GMRES on the columns (the default off the
        // column), its update corrected to conserve the grains
        // (`a_tilted_closed_box_conserves_its_grains` holds 5e-14).
        let change = (b.grain_volume_final - b.grain_volume_initial).abs() / b.grain_volume_initial;
        assert!(change < 1e-10, "{closures}: grain volume {change:e}");
        eprintln!(
            "{closures}, φ0 = {phi0}: steps {} / {}, series within {worst:e} of their largest",
            a.stats.steps, b.stats.steps
        );
    }
}

/// A closed tilted box of clear fluid: nothing drives a flow (the grains
/// carry the buoyant weight; p is the excess over the fluid's hydrostatics).
#[test]
fn a_closed_tilted_box_of_fluid_stays_at_rest() {
    let (sim, _) = tilt_state(&["bed.phi0=0.592", "mesh.cells_y=60"]);
    let grid = Grid::plane(
        Axis::graded_both_ends(6, 0.02, 2.0, false),
        Axis::graded(8, 0.01, 2.0, false),
    );
    let opts = sim.case.solver.clone();
    let l = Layout::new(&grid);
    let mut x = vec![0.0; l.len()];
    for k in (PHI_PL..l.len()).step_by(NV) {
        x[k] = 0.57;
    }
    let mut s = Stepper::new(tilted(&sim, grid, &opts), opts, 0.0, x);
    while s.t < 10.0 {
        s.step(f64::INFINITY).expect("steps");
    }
    for k in 0..l.len() {
        let (i, j, var) = l.locate(k);
        let bound = match var {
            US | UF | VS | VF => 1e-15,
            P => 1e-10,
            _ => f64::INFINITY,
        };
        assert!(
            s.x[k].abs() <= bound,
            "{} in cell ({i}, {j}) = {:e}",
            NAMES[var],
            s.x[k]
        );
        if var == PHI {
            assert_eq!(s.x[k], 0.0);
        }
    }
}

/// A settled bed in a closed box at θ = 0 is a static equilibrium: the
/// velocities stay at round-off and the fields do not move.
#[test]
fn a_horizontal_settled_bed_in_a_closed_box_stays_at_rest() {
    let (sim, x0) = tilt_state(&["bed.phi0=0.592", "mesh.cells_y=60"]);
    let opts = sim.case.solver.clone();
    let grid = Grid::plane(
        Axis::graded_both_ends(5, 0.01, 2.0, false),
        sim.settle_grid.y.clone(),
    );
    let l = Layout::new(&grid);
    let x = tile_column(&Layout::new(&sim.settle_grid), &x0, &l);
    let flat = [0.0, -sim.case.physics.gravity];
    let d = Discretisation::new(grid, sim.closures.clone(), flat, false, &opts);
    let mut s = Stepper::new(d, opts, 0.0, x.clone());
    while s.t < 20.0 {
        s.step(f64::INFINITY).expect("steps");
    }
    for (k, (now, then)) in s.x.iter().zip(&x).enumerate() {
        let (i, j, var) = l.locate(k);
        let moved = (now - then).abs();
        let bound = match var {
            US | UF | VS | VF => 1e-12,
            PHI => 1e-12,
            _ => 1e-6,
        };
        assert!(
            moved <= bound,
            "{} in cell ({i}, {j}) moved by {moved:e}",
            NAMES[var]
        );
    }
}

/// A loose bed (60 cells) at the tilt in a closed box of `nx` columns
/// 0.012 m long in all, graded ×`ratio` towards both walls: the case, the
/// box's grid and its state, the column copied along x.
fn loose_box(nx: usize, ratio: f64) -> (Simulation, Grid, Vec<f64>) {
    let (sim, x0) = tilt_state(&["bed.phi0=0.566", "mesh.cells_y=60"]);
    let grid = Grid::plane(
        Axis::graded_both_ends(nx, 0.012, ratio, false),
        sim.settle_grid.y.clone(),
    );
    let x = tile_column(&Layout::new(&sim.settle_grid), &x0, &Layout::new(&grid));
    (sim, grid, x)
}

/// A bed tilted to 25° in a closed box flows towards the lower wall; its
/// grain volume is conserved to round-off (5e-14; the issue asks 1e-12)
/// with the direct sparse solver and with each Krylov path: GMRES on
/// lagged factors (and the direct solves it falls back to), and GMRES on
/// the column preconditioner, which here solves every system itself, at
/// the default tolerance and at 1e-3. There GMRES's residual alone moves
/// the grain volume by 1.7e-13 in these 2 s; `Stepper::conserve_grains`
/// removes it.
#[test]
fn a_tilted_closed_box_conserves_its_grains() {
    let (sim, grid, x) = loose_box(6, 2.0);
    let l = Layout::new(&grid);
    let default = sim.case.solver.krylov_tolerance;
    let (linear_p, harmonic_p) = (AlongBedPressure::Linear, AlongBedPressure::Harmonic);
    for (linear, tolerance, along_bed_pressure) in [
        (Linear::Direct, default, linear_p),
        (Linear::Krylov, default, linear_p),
        (Linear::Columns, default, linear_p),
        (Linear::Columns, 1e-3, linear_p),
        (Linear::Columns, default, harmonic_p),
    ] {
        let bound = 5e-14;
        let opts = Numerics {
            linear,
            krylov_tolerance: tolerance,
            along_bed_pressure,
            ..sim.case.solver.clone()
        };
        let mut s = Stepper::new(tilted(&sim, grid.clone(), &opts), opts, 0.0, x.clone());
        let before = grains(&s.disc, &s.x);
        while s.t < 2.0 {
            s.step(f64::INFINITY).expect("steps");
        }
        let after = grains(&s.disc, &s.x);
        let change = (after - before).abs() / before;
        assert!(change < bound, "{linear:?}: relative change {change:e}");
        // The bed has moved: down-slope grain velocity somewhere.
        let umax = (0..l.len())
            .step_by(NV)
            .map(|b| s.x[b + US])
            .fold(0.0f64, f64::max);
        assert!(umax > 1e-6, "{linear:?}: largest u^s_x {umax:e}");
        if linear != Linear::Direct {
            assert!(s.stats.krylov_iterations > 0, "{:?}", s.stats);
        }
        if linear == Linear::Columns {
            assert_eq!(s.stats.krylov_fallbacks, 0, "{:?}", s.stats);
        }
        eprintln!("{linear:?}: {:?}, grain change {change:e}", s.stats);
    }
}

/// The graded loose box of 8 columns 1 s after the tilt (its bed moving),
/// and the BDF1 coefficients of a step of 10 ms from there.
fn moving_box() -> (Stepper, Bdf) {
    let (sim, grid, x) = loose_box(8, 3.0);
    let opts = Numerics {
        linear: Linear::Direct,
        ..sim.case.solver.clone()
    };
    let mut s = Stepper::new(tilted(&sim, grid, &opts), opts.clone(), 0.0, x);
    while s.t < 1.0 {
        s.step(f64::INFINITY).expect("steps");
    }
    let bdf = Bdf {
        c0: 1.0 / 0.01,
        hist: s.x.iter().map(|v| -v / 0.01).collect(),
    };
    (s, bdf)
}

/// What an assembly produced, as bits: the residual and the Jacobian's
/// merged entries.
type Bits = (Vec<u64>, Vec<(usize, usize, u64)>);

fn bits(r: &[f64], a: &SparseLu) -> Bits {
    let entries = a.entries().into_iter().map(|(c, r, v)| (c, r, v.to_bits()));
    (r.iter().map(|v| v.to_bits()).collect(), entries.collect())
}

/// One way to assemble at a state into a workspace, residual and matrix
/// (none: residual only); `true` at the first assembly (the viscosities
/// are frozen there).
type Assembler<'a> = dyn Fn(&[f64], &mut Workspace, &mut [f64], Option<&mut SparseLu>, bool) + 'a;

/// The parallel assembly is the single-thread one bit for bit, whatever
/// the number of windows of rows and of threads: the residual and the
/// Jacobian of a first assembly (every entry outside the pattern) and of a
/// later one (into the pattern), a residual-only assembly, and the
/// viscosities frozen at the predictor.
#[test]
fn a_parallel_assembly_is_the_single_thread_one_bit_for_bit() {
    let (s, bdf) = moving_box();
    let d = &s.disc;
    let n = d.len();
    let later: Vec<f64> =
        s.x.iter()
            .enumerate()
            .map(|(k, v)| v * (1.0 + 1e-3 * (k as f64).sin()))
            .collect();
    // First assembly at the state, the frozen viscosities recorded; a
    // solve builds the pattern; the next assembly, at `later`, fills it;
    // then a residual-only one at `later`.
    let assemble = |assemble: &Assembler| {
        let mut ws = Workspace::new(&d.grid);
        let mut a = SparseLu::new(n, Method::Direct);
        let mut r = vec![0.0; n];
        assemble(&s.x, &mut ws, &mut r, Some(&mut a), true);
        let first = bits(&r, &a);
        let mut b: Vec<f64> = r.iter().map(|v| -v).collect();
        a.solve(&mut b).expect("solves");
        a.clear();
        assemble(&later, &mut ws, &mut r, Some(&mut a), false);
        let second = bits(&r, &a);
        r.fill(0.0);
        assemble(&later, &mut ws, &mut r, None, false);
        let values: Vec<u64> = r.iter().map(|v| v.to_bits()).collect();
        (first, second, values)
    };
    let reference = assemble(&|x, ws, r, a, freeze| match a {
        Some(a) if freeze => {
            ws.freeze_next();
            d.assemble(x, &bdf, ws, r, a)
        }
        Some(a) => d.assemble(x, &bdf, ws, r, a),
        None => d.assemble(x, &bdf, ws, r, &mut NoJacobian),
    });
    assert!(reference.1.1.len() > 10 * n, "a Jacobian was assembled");
    for windows in [2, 3, 5, 15] {
        let got = assemble(&|x, ws, r, a, freeze| {
            if freeze {
                d.freeze_viscosity(x, ws);
            }
            match a {
                Some(a) => d.assemble_windows(x, &bdf, ws, r, a, windows),
                None => d.assemble_windows(x, &bdf, ws, r, &mut NoJacobian, windows),
            }
        });
        assert!(got == reference, "{windows} windows");
    }
    for threads in [1, 2, 3] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a thread pool");
        let got = pool.install(|| {
            assemble(&|x, ws, r, a, freeze| match a {
                Some(a) if freeze => {
                    ws.freeze_next();
                    d.assemble_parallel(x, &bdf, ws, r, a)
                }
                Some(a) => d.assemble_parallel(x, &bdf, ws, r, a),
                None => d.assemble_parallel(x, &bdf, ws, r, &mut NoJacobian),
            })
        });
        assert!(got == reference, "{threads} threads");
    }
}

/// An interrupt abandons the step under way and leaves the stepper as it
/// was before it (state, counters, rescue level): stepping on once the flag
/// is lowered gives the uninterrupted run bit for bit. Also with the flag
/// raised by another thread while steps run.
#[test]
fn an_interrupt_abandons_the_step_and_leaves_the_stepper_as_before() {
    let (sim, grid, x) = loose_box(6, 2.0);
    let opts = sim.case.solver.clone();
    let stepper = || {
        Stepper::new(
            tilted(&sim, grid.clone(), &opts),
            opts.clone(),
            0.0,
            x.clone(),
        )
    };
    let mut whole = stepper();
    for _ in 0..12 {
        whole.step(f64::INFINITY).expect("steps");
    }
    let flag = Arc::new(AtomicBool::new(false));
    let mut split = stepper();
    split.set_interrupt(flag.clone());
    for n in 0..12 {
        if n == 6 {
            flag.store(true, Ordering::Relaxed);
            let before = split.state();
            match split.step(f64::INFINITY) {
                Err(StepError::Interrupted { t }) => assert_eq!(t, before.t),
                other => panic!("not interrupted: {other:?}"),
            }
            assert!(
                split.state() == before,
                "the interrupted step changed the stepper"
            );
            flag.store(false, Ordering::Relaxed);
        }
        split.step(f64::INFINITY).expect("steps");
    }
    // The same but for the wall times.
    let counted = |s: StepperState| StepperState {
        stats: s.stats.counters(),
        ..s
    };
    assert!(
        counted(split.state()) == counted(whole.state()),
        "the run parted after the interrupt"
    );
    // Raised from another thread, mid-step or between steps; also on the
    // Krylov path, whose step refactors and keeps the factors, and whose
    // pattern grows in its first steps (both in the state).
    let mut raced = stepper();
    let before = interrupted_after(&mut raced, 30);
    assert!(
        raced.state() == before,
        "the interrupted step changed the stepper"
    );
    let krylov = Numerics {
        linear: Linear::Krylov,
        ..opts.clone()
    };
    let mut raced = Stepper::new(tilted(&sim, grid.clone(), &krylov), krylov, 0.0, x.clone());
    raced.step(f64::INFINITY).expect("steps");
    let before = interrupted_after(&mut raced, 30);
    assert!(
        before
            .linear
            .as_ref()
            .is_some_and(|l| !l.row_idx.is_empty()),
        "no pattern before the interrupted step"
    );
    assert!(
        raced.state() == before,
        "the interrupted step changed the Krylov path's stepper"
    );
    // A narrow periodic row, where the column sweep fails on most systems
    // and the spell (in the state) changes within a step: an
    // interrupt after some of its solves leaves the spell as it was.
    let (sim, x0) = tilt_state(&["bed.phi0=0.566", "mesh.cells_y=60"]);
    let row = Grid::plane(Axis::uniform(3, 9e-4, true), sim.settle_grid.y.clone());
    let x = tile_column(&Layout::new(&sim.settle_grid), &x0, &Layout::new(&row));
    let opts = sim.case.solver.clone();
    let mut narrow = Stepper::new(tilted(&sim, row, &opts), opts, 0.0, x);
    let mut spells = std::collections::BTreeSet::new();
    for _ in 0..6 {
        narrow.step(f64::INFINITY).expect("steps");
        spells.insert(narrow.state().linear_spell);
    }
    assert!(narrow.stats.krylov_fallbacks > 0, "{:?}", narrow.stats);
    assert!(spells.len() > 1, "the spell never changed: {spells:?}");
    let before = interrupted_after(&mut narrow, 5);
    assert!(
        narrow.state() == before,
        "the interrupted step changed the narrow row's stepper"
    );
}

/// Steps `s` until an interrupt raised from another thread `ms`
/// milliseconds from now abandons a step; returns the state before it.
fn interrupted_after(s: &mut Stepper, ms: u64) -> StepperState {
    let flag = Arc::new(AtomicBool::new(false));
    s.set_interrupt(flag.clone());
    let raiser = {
        let flag = flag.clone();
        std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_millis(ms));
            flag.store(true, Ordering::Relaxed);
        })
    };
    let before = loop {
        let before = s.state();
        match s.step(f64::INFINITY) {
            Ok(_) => continue,
            Err(StepError::Interrupted { .. }) => break before,
            Err(e) => panic!("{e}"),
        }
    };
    raiser.join().expect("the raiser");
    before
}

/// The Krylov path (GMRES, preconditioned by the sweep over the x-columns)
/// solves a Newton system of a graded closed box with a
/// moving bed to its tolerance in a bounded number of iterations, and its
/// solution is the direct solve's.
#[test]
fn the_krylov_path_matches_the_direct_solve_on_a_graded_box() {
    let (s, bdf) = moving_box();
    let l = s.disc.layout;
    let d = &s.disc;
    let n = d.len();
    let mut ws = Workspace::new(&d.grid);
    d.freeze_viscosity(&s.x, &mut ws);
    let tolerance = 1e-10;
    let mut direct = SparseLu::new(n, Method::Direct);
    let mut krylov = SparseLu::new(
        n,
        Method::Columns {
            nx: l.nx,
            ny: l.ny,
            tolerance,
            max_iterations: 200,
        },
    );
    let mut r = vec![0.0; n];
    d.assemble(&s.x, &bdf, &mut ws, &mut r, &mut direct);
    r.fill(0.0);
    d.assemble(&s.x, &bdf, &mut ws, &mut r, &mut krylov);
    let b: Vec<f64> = r.iter().map(|v| -v).collect();
    let (mut xd, mut xk) = (b.clone(), b.clone());
    direct.solve(&mut xd).expect("direct solve");
    krylov.solve(&mut xk).expect("Krylov solve");
    let st = krylov.stats;
    assert_eq!((st.factorisations, st.krylov_fallbacks), (0, 0), "{st:?}");
    assert!(st.krylov_iterations <= 40, "{st:?}");
    // Its row-scaled residual is within the tolerance.
    let mut ax = vec![0.0; n];
    krylov.multiply(&xk, &mut ax);
    let rs = krylov.row_scale();
    let norm = |f: &dyn Fn(usize) -> f64| (0..n).map(|k| f(k).powi(2)).sum::<f64>().sqrt();
    let res = norm(&|k| rs[k] * (ax[k] - b[k]));
    let rhs = norm(&|k| rs[k] * b[k]);
    assert!(res <= tolerance * rhs, "residual {res:e} of {rhs:e}");
    // Each unknown agrees with the direct solve, relative to its slot's
    // largest update.
    for (var, name) in NAMES.iter().enumerate().take(NV) {
        let big = (var..n)
            .step_by(NV)
            .map(|k| xd[k].abs())
            .fold(0.0, f64::max);
        let diff = (var..n)
            .step_by(NV)
            .map(|k| (xk[k] - xd[k]).abs())
            .fold(0.0, f64::max);
        eprintln!("{}: largest update {big:e}, difference {diff:e}", name);
        assert!(diff <= 1e-6 * big, "{}: {diff:e} of {big:e}", name);
    }
    eprintln!("{st:?}");
}

/// GMRES on the column sweep gives the same bits on 1, 2 and 3 threads
/// (the sweep's two halves, the product by rows and the chunked vector
/// operations run in parallel), on a box of more unknowns than one chunk
/// of GMRES's vector operations, and it solves the system.
#[test]
fn a_columns_solve_gives_the_same_bits_on_any_number_of_threads() {
    let (sim, grid, x) = loose_box(10, 3.0);
    let opts = sim.case.solver.clone();
    let d = tilted(&sim, grid, &opts);
    let l = d.layout;
    let n = d.len();
    assert!(n > 4096, "{n} unknowns: several chunks");
    let bdf = Bdf {
        c0: 1.0 / 0.01,
        hist: x.iter().map(|v| -v / 0.01).collect(),
    };
    let mut ws = Workspace::new(&d.grid);
    d.freeze_viscosity(&x, &mut ws);
    let method = Method::Columns {
        nx: l.nx,
        ny: l.ny,
        tolerance: 1e-8,
        max_iterations: 200,
    };
    let mut runs = Vec::new();
    for threads in [1, 2, 3] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a thread pool");
        let mut a = SparseLu::new(n, method);
        let mut r = vec![0.0; n];
        d.assemble(&x, &bdf, &mut ws, &mut r, &mut a);
        let b: Vec<f64> = r.iter().map(|v| -v).collect();
        let mut dx = b.clone();
        pool.install(|| a.solve(&mut dx)).expect("solves");
        let st = a.stats;
        assert_eq!((st.factorisations, st.krylov_fallbacks), (0, 0), "{st:?}");
        let mut ax = vec![0.0; n];
        a.multiply(&dx, &mut ax);
        let rs = a.row_scale();
        let norm = |f: &dyn Fn(usize) -> f64| (0..n).map(|k| f(k).powi(2)).sum::<f64>().sqrt();
        let res = norm(&|k| rs[k] * (ax[k] - b[k]));
        assert!(
            res <= 1e-8 * norm(&|k| rs[k] * b[k]),
            "{threads} threads: {res:e}"
        );
        let bits: Vec<u64> = dx.iter().map(|v| v.to_bits()).collect();
        runs.push((st.krylov_iterations, bits));
    }
    assert!(runs[0].0 > 1, "{} GMRES iterations", runs[0].0);
    assert!(
        runs.iter().all(|r| *r == runs[0]),
        "the threads changed the solve"
    );
}

/// The identity behind the grain-volume correction of an iterative solve
/// (`Stepper::conserve_grains`): on a graded closed box with a moving bed,
/// the φ rows of the Jacobian weighted by their cells' volumes sum to
/// c₀ V on the φ columns and to round-off on every other column (the
/// fluxes cancel between cells and vanish at the walls).
#[test]
fn the_volume_weighted_grain_rows_sum_to_the_grain_volume() {
    let (s, bdf) = moving_box();
    let d = &s.disc;
    let l = d.layout;
    let n = d.len();
    let mut ws = Workspace::new(&d.grid);
    d.freeze_viscosity(&s.x, &mut ws);
    let mut a = SparseLu::new(n, Method::Direct);
    let mut r = vec![0.0; n];
    d.assemble(&s.x, &bdf, &mut ws, &mut r, &mut a);
    let volume = |k: usize| {
        let (c, j, _) = l.locate(k);
        let (i, j, kz) = l.cell(c, j);
        d.grid.volume_at(i, j, kz)
    };
    let (mut sum, mut scale) = (vec![0.0; n], vec![0.0f64; n]);
    for (col, row, v) in a.entries() {
        if row % NV == PHI {
            sum[col] += v * volume(row);
            scale[col] = scale[col].max((v * volume(row)).abs());
        }
    }
    for k in 0..n {
        if k % NV == PHI {
            let expected = bdf.c0 * volume(k);
            assert!(
                (sum[k] - expected).abs() <= 1e-9 * expected,
                "φ column {k}: {} against c0 V = {expected}",
                sum[k]
            );
        } else {
            assert!(
                sum[k].abs() <= 1e-12 * scale[k].max(f64::MIN_POSITIVE),
                "{} column {k}: {} of terms up to {}",
                NAMES[k % NV],
                sum[k],
                scale[k]
            );
        }
    }
}

/// A run on a small closed box writes the along-slope series and the VTK
/// fields (every array the size of the grid, the collection listing every
/// frame), and its loose bed thins at the upper wall and thickens at the
/// lower one.
#[test]
fn a_box_run_writes_its_fields_and_the_bed_moves_down_slope() {
    let dir = tempfile::tempdir().unwrap();
    let case = common::case_path("fig2_phi0_0.592.toml");
    let sets = [
        "bed.phi0=0.566",
        "mesh.cells_x=6",
        "mesh.length=0.012",
        "mesh.x_boundary=\"walls\"",
        "mesh.cells_y=60",
        "time.end=2",
        "time.field_interval=1",
        "time.profiles=[]",
    ];
    let mut args = vec!["run", case.as_str(), "--out", "box", "--quiet"];
    for s in &sets {
        args.extend(["--set", s]);
    }
    let (code, _, err) = common::dilatant(&args, dir.path());
    assert_eq!(code, 0, "{err}");
    let run = dir.path().join("box");
    let (nx, ny) = (6, 60);
    // The collection and its frames.
    let pvd = std::fs::read_to_string(run.join("fields.pvd")).unwrap();
    let doc = roxmltree::Document::parse(&pvd).unwrap();
    let frames: Vec<(String, String)> = doc
        .descendants()
        .filter(|n| n.has_tag_name("DataSet"))
        .map(|n| {
            (
                n.attribute("timestep").unwrap().to_string(),
                n.attribute("file").unwrap().to_string(),
            )
        })
        .collect();
    assert_eq!(
        frames.iter().map(|f| f.0.as_str()).collect::<Vec<_>>(),
        ["0", "1", "2"]
    );
    for (_, file) in &frames {
        let bytes = std::fs::read(run.join(file)).unwrap();
        let marker = b"<AppendedData encoding=\"raw\">\n   _";
        let at = bytes
            .windows(marker.len())
            .position(|w| w == marker)
            .expect("appended data")
            + marker.len();
        let head = String::from_utf8(bytes[..at - marker.len()].to_vec()).unwrap();
        let text = head + "</VTKFile>";
        let doc = roxmltree::Document::parse(&text).unwrap();
        let mut names = Vec::new();
        for a in doc.descendants().filter(|n| n.has_tag_name("DataArray")) {
            let Some(offset) = a.attribute("offset") else {
                continue;
            };
            let name = a.attribute("Name").unwrap();
            let comps: usize = a.attribute("NumberOfComponents").unwrap().parse().unwrap();
            let values = match name {
                "x" => nx + 1,
                "y" => ny + 1,
                "z" => 1,
                _ => nx * ny * comps,
            };
            let k = at + offset.parse::<usize>().unwrap();
            let size = u64::from_le_bytes(bytes[k..k + 8].try_into().unwrap()) as usize;
            assert_eq!(size, values * 8, "{file}: {name}");
            names.push(name.to_string());
        }
        for want in [
            "phi",
            "p",
            "p_particle",
            "phi_pl",
            "iv",
            "u_solid",
            "u_fluid",
            "u_mixture",
        ] {
            assert!(names.iter().any(|n| n == want), "{file}: no {want}");
        }
    }
    // The along-slope series: a row per time and column.
    let slope = std::fs::read_to_string(run.join("slope.csv")).unwrap();
    let rows: Vec<Vec<f64>> = slope
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 3 * nx);
    let h = |t: usize, i: usize| rows[t * nx + i][2];
    assert!(h(2, 0) < h(0, 0), "no thinning at the upper wall");
    assert!(h(2, nx - 1) > h(0, nx - 1), "no pile-up at the lower wall");
    let fronts = std::fs::read_to_string(run.join("fronts.csv")).unwrap();
    let m: Vec<f64> = fronts
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(2).unwrap().parse().unwrap())
        .collect();
    assert_eq!(m.len(), 3);
    assert!(m.iter().all(|v| ((v - m[0]) / m[0]).abs() < 1e-12), "{m:?}");
    // `plot` draws the box's field maps and its along-slope figure too,
    // with the probes of the column of the same bed overlaid.
    let mut args = vec!["run", case.as_str(), "--out", "col", "--quiet"];
    for s in [
        "bed.phi0=0.566",
        "mesh.cells_y=60",
        "time.end=2",
        "time.profiles=[]",
    ] {
        args.extend(["--set", s]);
    }
    let (code, _, err) = common::dilatant(&args, dir.path());
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = common::dilatant(
        &["plot", "box", "--out", "figs", "--with", "col"],
        dir.path(),
    );
    assert_eq!(code, 0, "{err}");
    for name in ["timeseries", "box_fields", "box_slope"] {
        common::assert_figure_file(&dir.path().join(format!("figs/{name}.png")));
    }
    let svg = std::fs::read_to_string(dir.path().join("figs/box_slope.svg")).unwrap();
    assert_eq!(
        svg.matches("col (K2 = 1)").count(),
        2,
        "the column in both probe panels"
    );
}

/// SedFoam's 2-D probes on the column: the velocity probe, 0.5 mm below the
/// bed's height at the tilt, is slower than the surface and moving; the
/// pressure probe, basal p minus p just above the bed, is the basal excess
/// pressure where the clear fluid above the bed carries none.
#[test]
fn the_probes_read_inside_the_bed_and_above_it() {
    let (_, out) = run(&["bed.phi0=0.592", "mesh.cells_y=125", "time.end=20"]);
    for s in out.samples.iter().filter(|s| s.t >= 1.0) {
        let (u, us) = (s.u_probe.unwrap(), s.u_surf.unwrap());
        assert!(
            u > 0.0 && u < us,
            "t = {}: u_probe {u} against u_surf {us}",
            s.t
        );
        let p = s.p_probe.unwrap();
        assert!(
            (p - s.p_bottom).abs() < 0.01,
            "t = {}: p_probe {p} against p_bottom {}",
            s.t,
            s.p_bottom
        );
    }
}

/// The quick Hele-Shaw case (`cases/hele-shaw/hele-shaw_quick.toml`) with
/// `sets`, run to its end by the library.
fn quick(sets: &[&str]) -> (Simulation, Outcome) {
    let path = common::case_path("hele-shaw/hele-shaw_quick.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let case = Case::parse(&text, &path, "quick", &sets).expect("valid case");
    let sim = Simulation::new(case);
    let out = sim.run(&mut dilatant::simulation::Silent).expect("runs");
    assert!(out.stopped.is_none(), "stopped: {:?}", out.stopped);
    (sim, out)
}

/// The loose bed of the quick box (paper §3.5, figures 13–14): it thins at
/// the upper wall and piles up at the lower one, with positive excess pore
/// pressure in the pile; the fluid above the bed flows up the slope, and
/// the mixture's flux through the mid-length cross-section vanishes (a
/// closed box) against the grains' flux through it.
#[test]
fn the_quick_loose_box_thins_upslope_piles_downslope_and_drives_a_return_flow() {
    let (sim, out) = quick(&["bed.phi0=0.566", "time.end=20"]);
    let g = &sim.grid;
    let (nx, ny) = (g.nx(), g.ny());
    let l = Layout::new(g);
    let x = &out.final_state;
    let last = out.slope.last().expect("slope rows");
    let mid = nx / 2;
    let h = |i: usize| last.h_bed[i].expect("a bed in every column");
    let h_start = out.slope[0].h_bed[mid].unwrap();
    assert!(h(0) < 0.9 * h(mid), "upper wall {} vs mid {}", h(0), h(mid));
    assert!(
        h(nx - 1) > 1.05 * h(mid),
        "lower wall {} vs mid {}",
        h(nx - 1),
        h(mid)
    );
    assert!((h(mid) - h_start).abs() < 0.1 * h_start, "mid-length moved");
    // Excess pore pressure at the bottom of the pile, against the clear
    // fluid above it (the level of p is arbitrary in a closed box).
    let above = (0..ny)
        .find(|&j| g.y.centre(j) > h(nx - 1) + 2e-3)
        .expect("fluid above the pile");
    let pile = x[l.idx(nx - 1, 0, P)] - x[l.idx(nx - 1, above, P)];
    assert!(pile > 0.0, "p in the pile {pile} Pa");
    // Through the mid-length x-face (the left face of column `mid`), with
    // the face contents the scheme carries.
    let d = tilted(&sim, g.clone(), &sim.case.solver);
    let (mut mixture, mut grains, mut fluid_above) = (0.0, 0.0, 0.0);
    for j in 0..ny {
        let dy = g.y.width(j);
        let (solid, fluid) = d.x_face_fluxes(x, mid, j, 0);
        mixture += (solid + fluid) * dy;
        grains += solid * dy;
        if g.y.centre(j) > h(mid) + 1e-3 {
            fluid_above += x[l.idx(mid, j, UF)] * dy;
        }
    }
    assert!(grains > 0.0, "grains flow down the slope: {grains}");
    assert!(fluid_above < 0.0, "fluid above the bed: {fluid_above}");
    assert!(
        mixture.abs() < 1e-6 * grains,
        "mixture {mixture} vs grains {grains}"
    );
}

/// The dense bed of the quick box: dilating before it flows, it sucks fluid
/// in, so the probe's pore pressure (bottom minus above the bed, at
/// mid-length) is negative while the probe creeps down the slope at less
/// than a tenth of the bed's steady flowing speed (the closed form).
#[test]
fn the_quick_dense_box_has_negative_pore_pressure_at_the_probe_before_it_flows() {
    let (sim, out) = quick(&["bed.phi0=0.592", "time.end=20"]);
    let steady = sim
        .steady_surface_velocity()
        .expect("a steady state")
        .u_surf;
    let early: Vec<_> = out.samples.iter().filter(|s| s.t >= 2.0).collect();
    assert!(early.len() >= 10);
    for s in &early {
        let (p, u) = (
            s.p_probe.expect("probe pressure"),
            s.u_probe.expect("probe"),
        );
        assert!(p < -1.0, "t = {} s: p_probe {p} Pa", s.t);
        assert!(
            u > 0.0 && u < 0.1 * steady,
            "t = {} s: u_probe {u} m/s",
            s.t
        );
    }
}

/// The 2-D state `x` on `plane` copied to every z-layer of `slab`, the
/// span-wise velocities zero.
fn extrude(plane: &Layout, x: &[f64], slab: &Layout) -> Vec<f64> {
    let mut out = vec![0.0; slab.len()];
    for j in 0..slab.ny {
        for k in 0..slab.nz {
            for i in 0..slab.nx {
                for var in 0..NV {
                    out[slab.idx_at((i, j, k), var)] = x[plane.idx(i, j, var)];
                }
            }
        }
    }
    out
}

/// The largest difference between each z-layer of the slab state `s` and
/// the plane state `x`, per slot, relative to the slot's largest magnitude
/// in `x`, but for the ghost solid velocities of cells with φ below
/// `ghost` (there the solution does not determine them); and the largest
/// span-wise velocity of `s`.
fn slab_against_plane(
    plane: &Layout,
    x: &[f64],
    slab: &Layout,
    s: &[f64],
    ghost: f64,
) -> (f64, f64) {
    let mut worst = 0.0f64;
    for var in 0..NV {
        let big = (var..x.len())
            .step_by(NV)
            .map(|k| x[k].abs())
            .fold(0.0, f64::max);
        if big == 0.0 {
            continue;
        }
        for j in 0..slab.ny {
            for k in 0..slab.nz {
                for i in 0..slab.nx {
                    let solid = matches!(var, US | VS);
                    if solid && x[plane.idx(i, j, PHI)] < ghost {
                        continue;
                    }
                    let a = x[plane.idx(i, j, var)];
                    let b = s[slab.idx_at((i, j, k), var)];
                    worst = worst.max((a - b).abs() / big);
                }
            }
        }
    }
    let phi = |k: usize| s[k - k % slab.nv + PHI];
    let w = (0..s.len())
        .filter(|&k| k % slab.nv == WF || (k % slab.nv == WS && phi(k) >= ghost))
        .map(|k| s[k].abs())
        .fold(0.0, f64::max);
    (worst, w)
}

/// A slab two cells deep, periodic and uniform along z (the 3-D operators:
/// z-faces, z-fluxes, the edges along x and y, the six-component strain
/// norm, ten unknowns a cell) is the 2-D box. On the tilted loose box of
/// 4 graded columns with walls, its residual at the box's state is the
/// box's in every layer, and driven over the box's own time steps for 1 s
/// after the tilt its state stays the box's in every layer within the
/// Newton tolerance, with no span-wise flow.
#[test]
fn a_slab_uniform_along_z_is_the_plane_box() {
    const END: f64 = 1.0;
    let (sim, grid, x) = loose_box(4, 2.0);
    let slab = Grid::solid(grid.x.clone(), grid.y.clone(), Axis::uniform(2, 3e-3, true));
    let (lp, ls) = (Layout::new(&grid), Layout::new(&slab));
    assert_eq!(ls.nv, 10);
    let opts = Numerics {
        linear: Linear::Direct,
        ..sim.case.solver.clone()
    };
    let mut plane = Stepper::new(tilted(&sim, grid, &opts), opts.clone(), 0.0, x.clone());
    let xs = extrude(&lp, &x, &ls);
    let mut solid = Stepper::new(tilted(&sim, slab, &opts), opts, 0.0, xs);
    // The residuals at the tilt, with the BDF1 history of a 1 ms step.
    let residual = |s: &Stepper, state: &[f64]| {
        let bdf = Bdf {
            c0: 1e3,
            hist: state.iter().map(|v| -1e3 * v).collect(),
        };
        let mut ws = Workspace::new(&s.disc.grid);
        let mut r = vec![0.0; state.len()];
        s.disc
            .assemble(state, &bdf, &mut ws, &mut r, &mut NoJacobian);
        r
    };
    let (rp, rs) = (residual(&plane, &plane.x), residual(&solid, &solid.x));
    let (worst, w) = slab_against_plane(&lp, &rp, &ls, &rs, f64::NEG_INFINITY);
    assert!(worst < 1e-12, "residual: {worst:e} of the largest");
    assert!(w < 1e-12, "span-wise momentum residual {w:e}");
    // Over the box's own steps while the slab accepts them (their error
    // norms differ: the slab's counts its span-wise velocities), then
    // each on its own steps to the same end.
    let (mut same, mut steps) = (true, 0);
    while plane.t < END {
        let h = plane.step(END - plane.t).expect("the box steps");
        if same {
            same = solid.step(h).expect("the slab steps") == h;
            steps += same as usize;
        }
    }
    while solid.t < END {
        solid.step(END - solid.t).expect("the slab steps");
    }
    let (worst, w) = slab_against_plane(&lp, &plane.x, &ls, &solid.x, 1e-3);
    let umax = (US..plane.x.len())
        .step_by(NV)
        .map(|k| plane.x[k].abs())
        .fold(0.0, f64::max);
    eprintln!(
        "{steps} of {} steps the same: layers within {worst:e} of the box at {END} s, \
         |u_z| ≤ {w:e} (|u_x| ≤ {umax:e})",
        plane.stats.steps
    );
    assert!(umax > 1e-6, "the bed moves: |u_x| ≤ {umax:e}");
    assert!(worst < 1e-3, "state: {worst:e} of the largest");
    assert!(w < 1e-9 * umax, "span-wise velocity {w:e}");
}

/// A closed 3-D box (walls on all six sides) conserves its grains with the
/// direct solver to 1e-12, and with the 3-D default (GMRES on lagged
/// factors) to 1e-10, while its bed, uneven along z, flows along z as well
/// as down the slope.
#[test]
fn a_closed_3d_box_conserves_its_grains() {
    let (sim, grid, x) = loose_box(4, 2.0);
    let z = Axis::graded_both_ends(3, 3e-3, 2.0, false);
    let boxed = Grid::solid(grid.x.clone(), grid.y.clone(), z);
    let (lp, lb) = (Layout::new(&grid), Layout::new(&boxed));
    let mut xb = extrude(&lp, &x, &lb);
    // A bed 2 % looser in the first layer, 2 % denser in the last.
    for j in 0..lb.ny {
        for k in 0..lb.nz {
            for i in 0..lb.nx {
                xb[lb.idx_at((i, j, k), PHI)] *= 1.0 + 0.02 * (k as f64 - 1.0);
            }
        }
    }
    let opts = |linear| Numerics {
        linear,
        ..sim.case.solver.clone()
    };
    let stepper = |linear| {
        let opts = opts(linear);
        Stepper::new(tilted(&sim, boxed.clone(), &opts), opts, 0.0, xb.clone())
    };
    let volume = |x: &[f64]| -> f64 {
        let mut v = 0.0;
        for j in 0..lb.ny {
            for k in 0..lb.nz {
                for i in 0..lb.nx {
                    v += x[lb.idx_at((i, j, k), PHI)] * boxed.volume_at(i, j, k);
                }
            }
        }
        v
    };
    // GMRES on lagged factors, 2 ms (at this size it is ~10× slower than
    // the direct solve: about 50 iterations a solve).
    let mut s = stepper(Linear::Auto);
    let before = volume(&s.x);
    while s.t < 0.002 {
        s.step(f64::INFINITY).expect("steps");
    }
    let change = (volume(&s.x) - before).abs() / before;
    eprintln!("GMRES: {:?}, grain change {change:e}", s.stats);
    assert!(change < 1e-10, "GMRES: relative change {change:e}");
    assert!(s.stats.krylov_iterations > 0, "{:?}", s.stats);
    // The direct solver, 0.3 s.
    let mut s = stepper(Linear::Direct);
    while s.t < 0.3 {
        s.step(f64::INFINITY).expect("steps");
    }
    let change = (volume(&s.x) - before).abs() / before;
    let largest = |slot: usize| {
        (slot..s.x.len())
            .step_by(lb.nv)
            .map(|k| s.x[k].abs())
            .fold(0.0, f64::max)
    };
    let (ux, uz) = (largest(UF), largest(WF));
    eprintln!(
        "{} steps: grain change {change:e}, |u^f_x| ≤ {ux:e}, |u^f_z| ≤ {uz:e}",
        s.stats.steps
    );
    assert!(change < 1e-12, "relative change {change:e}");
    assert!(ux > 1e-6 && uz > 1e-3 * ux, "u^f_x {ux:e}, u^f_z {uz:e}");
}

/// A 3-D grid of one periodic x-cell (a slab across the slope) is no
/// column: the default solver is the general one, and it steps.
#[test]
fn a_slab_of_one_periodic_column_steps_on_the_general_solver() {
    let (sim, x0) = tilt_state(&["bed.phi0=0.566", "mesh.cells_y=60"]);
    let column = &sim.settle_grid;
    let slab = Grid::solid(
        column.x.clone(),
        column.y.clone(),
        Axis::uniform(2, 3e-3, true),
    );
    let x = extrude(&Layout::new(column), &x0, &Layout::new(&slab));
    let opts = sim.case.solver.clone();
    assert_eq!(opts.linear, Linear::Auto);
    let mut s = Stepper::new(tilted(&sim, slab, &opts), opts, 0.0, x);
    for _ in 0..5 {
        s.step(f64::INFINITY).expect("the slab steps");
    }
    assert!(s.stats.krylov_iterations > 0, "{:?}", s.stats);
}

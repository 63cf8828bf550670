//! The analytic Jacobian equals finite differences of the residual, on the
//! 1-D column, on 2-D grids with periodic and walled x, and on 3-D grids
//! with periodic and walled z, for both closure sets. The residual and Jacobian come from the same code (`Lin`), so this
//! checks the closures' partials, the chain rule and the stencils.

use dilatant::closures::{Closures, Form, StrainRate};
use dilatant::mesh::{Axis, Grid};
use dilatant::numerics::{AlongBedPressure, Numerics};
use dilatant::solver::discretisation::{Bdf, Discretisation, Workspace};
use dilatant::solver::layout::{NAMES, P, P_SS, PHI, PHI_PL, UF, US, VF, VS, WF, WS};
use dilatant::solver::lin::Sink;

struct Dense {
    n: usize,
    a: Vec<f64>,
}

impl Sink for Dense {
    fn add(&mut self, row: usize, col: u32, value: f64) {
        self.a[row * self.n + col as usize] += value;
    }
}

/// A plausible, asymmetric state: a bed of ~0.58 over 2/3 of the height, a
/// partly filled cell, clear fluid above; small sheared velocities.
fn state(d: &Discretisation) -> Vec<f64> {
    let l = d.layout;
    let mut x = vec![0.0; d.len()];
    let ny = l.ny;
    let bed = 2 * ny / 3;
    let mut seed = 7u64;
    let mut rnd = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    };
    for j in 0..ny {
        for i in 0..l.columns() {
            let phi = if j < bed {
                0.59 - 0.002 * j as f64 + 0.001 * rnd()
            } else if j == bed {
                0.31 + 0.01 * rnd()
            } else {
                1e-3 * (0.5 + rnd()).abs()
            };
            x[l.idx(i, j, PHI)] = phi;
            x[l.idx(i, j, PHI_PL)] = 0.565 + 0.01 * rnd();
            x[l.idx(i, j, P_SS)] = 0.05 * (0.5 + rnd());
            x[l.idx(i, j, P)] = 2.0 * rnd();
            let y = (j as f64 + 0.5) / ny as f64;
            x[l.idx(i, j, US)] = 1e-4 * y * (1.0 + 0.3 * rnd());
            x[l.idx(i, j, UF)] = 1e-4 * y * (1.0 + 0.3 * rnd());
            x[l.idx(i, j, VS)] = 1e-7 * rnd();
            x[l.idx(i, j, VF)] = 1e-7 * rnd();
            if l.nv > WS {
                x[l.idx(i, j, WS)] = 3e-5 * y * (1.0 + 0.3 * rnd());
                x[l.idx(i, j, WF)] = 3e-5 * y * (1.0 + 0.3 * rnd());
            }
            for &var in l.velocity_slots() {
                if l.is_dummy(i, j, var) {
                    x[l.idx(i, j, var)] = 0.0;
                }
            }
        }
    }
    x
}

/// A step's BDF data for `x`, a workspace with the viscosities frozen at
/// `x` itself (they are constants of the step, so finite differences see
/// the same function), and the residual and dense Jacobian at `x`.
fn assembled(d: &Discretisation, x: &[f64]) -> (Bdf, Workspace, Vec<f64>, Dense) {
    let n = d.len();
    let bdf = Bdf {
        c0: 1.5 / 0.01,
        hist: x.iter().map(|v| -1.4 / 0.01 * v).collect(),
    };
    let mut ws = Workspace::new(&d.grid);
    d.freeze_viscosity(x, &mut ws);
    let mut r = vec![0.0; n];
    let mut jac = Dense {
        n,
        a: vec![0.0; n * n],
    };
    d.assemble(x, &bdf, &mut ws, &mut r, &mut jac);
    (bdf, ws, r, jac)
}

fn check(d: &Discretisation, what: &str) {
    let n = d.len();
    let nv = d.layout.nv;
    let x = state(d);
    let (bdf, mut ws, r, jac) = assembled(d, &x);
    let mut none = dilatant::solver::lin::NoJacobian;
    let (mut rp, mut rm) = (vec![0.0; n], vec![0.0; n]);
    // The residual-only assembly (no gradients) gives the same residual,
    // bit for bit: the line search relies on it.
    d.assemble(&x, &bdf, &mut ws, &mut rp, &mut none);
    for k in 0..n {
        assert_eq!(
            r[k].to_bits(),
            rp[k].to_bits(),
            "{what}: residual-only row {k} differs: {} vs {}",
            rp[k],
            r[k]
        );
    }
    let row_max: Vec<f64> = (0..n)
        .map(|i| (0..n).map(|k| jac.a[i * n + k].abs()).fold(0.0, f64::max))
        .collect();
    let mut worst = (0.0f64, String::new());
    for k in 0..n {
        // Steps large enough to beat round-off in residuals of O(100), small
        // enough to stay on one side of the model's kinks.
        let h = match k % nv {
            PHI | PHI_PL => 1e-7,
            P | P_SS => 1e-6,
            US | UF | WS | WF => 1e-9,
            _ => 1e-11,
        };
        // Central differences at h and h/2, Richardson-extrapolated: the
        // smoothed switches (the solid's upwind donor, 1e-9 m/s wide) have
        // large third derivatives where a velocity sits inside their width.
        let mut central = |h: f64| -> Vec<f64> {
            let mut xp = x.clone();
            xp[k] += h;
            d.assemble(&xp, &bdf, &mut ws, &mut rp, &mut none);
            let mut xm = x.clone();
            xm[k] -= h;
            d.assemble(&xm, &bdf, &mut ws, &mut rm, &mut none);
            (0..n).map(|i| (rp[i] - rm[i]) / (2.0 * h)).collect()
        };
        let (coarse, fine) = (central(h), central(0.5 * h));
        for i in 0..n {
            let fd = (4.0 * fine[i] - coarse[i]) / 3.0;
            let an = jac.a[i * n + k];
            // Entries are compared with the largest entry of their row, times
            // the size of the unknown (so that columns of tiny unknowns such
            // as velocities are judged by the change they make).
            let scale = row_max[i].max(1e-300);
            let err = (fd - an).abs() / scale;
            if err > worst.0 {
                worst = (
                    err,
                    format!(
                        "row {} ({}) col {} ({}): analytic {an:e}, fd {fd:e}",
                        i / nv,
                        NAMES[i % nv],
                        k / nv,
                        NAMES[k % nv]
                    ),
                );
            }
        }
    }
    assert!(
        worst.0 < 2e-6,
        "{what}: worst mismatch {:e} at {}",
        worst.0,
        worst.1
    );
}

fn closures(paper: bool) -> Closures {
    let mut c = Closures::montella2021();
    if paper {
        c.drag = Form::Paper;
        c.fluid_stress = Form::Paper;
        c.shear_pressure = Form::Paper;
        c.strain_rate = StrainRate::Deviatoric;
        c.dilatancy.delta_clip = 0.9;
    }
    c
}

fn gravity(theta_deg: f64) -> [f64; 2] {
    let t = theta_deg.to_radians();
    [9.81 * t.sin(), -9.81 * t.cos()]
}

/// The discretisation of `grid` tilted to 25° with dilatancy on.
fn tilted(grid: Grid, c: Closures) -> Discretisation {
    Discretisation::new(grid, c, gravity(25.0), true, &Numerics::default())
}

/// The numerics with the particle pressure harmonic along the bed.
fn harmonic() -> Numerics {
    Numerics {
        along_bed_pressure: AlongBedPressure::Harmonic,
        ..Numerics::default()
    }
}

#[test]
fn column_jacobian_matches_finite_differences() {
    for paper in [false, true] {
        let grid = Grid::column(12, 1.2e-3, 1.0, 3e-4);
        let d = tilted(grid, closures(paper));
        check(
            &d,
            if paper {
                "column, paper"
            } else {
                "column, sedfoam"
            },
        );
    }
}

#[test]
fn stretched_column_jacobian_matches_finite_differences() {
    let grid = Grid::column(10, 1.0e-3, 3.0, 3e-4);
    let d = tilted(grid, closures(false));
    check(&d, "stretched column");
}

#[test]
fn two_d_jacobian_matches_finite_differences() {
    for periodic in [true, false] {
        let grid = Grid::plane(
            Axis::uniform(3, 6e-4, periodic),
            Axis::uniform(6, 6e-4, false),
        );
        let d = tilted(grid, closures(false));
        check(
            &d,
            if periodic {
                "2-D periodic"
            } else {
                "2-D walls"
            },
        );
    }
}

/// The box's grid: walls at both ends, graded in x (fine at both walls) and
/// in y, with both closure sets.
#[test]
fn graded_walled_box_jacobian_matches_finite_differences() {
    for paper in [false, true] {
        let grid = Grid::plane(
            Axis::graded_both_ends(5, 1.5e-3, 3.0, false),
            Axis::graded(6, 6e-4, 2.0, false),
        );
        let d = tilted(grid, closures(paper));
        check(
            &d,
            if paper {
                "graded box, paper"
            } else {
                "graded box, sedfoam"
            },
        );
    }
}

/// The particle pressure harmonic along the bed (`solver.along_bed_pressure`)
/// on the graded walled box and on a 3-D box (every edge family), for both
/// closure sets.
#[test]
fn the_harmonic_pressure_along_the_bed_has_the_finite_difference_jacobian() {
    for paper in [false, true] {
        let grid = Grid::plane(
            Axis::graded_both_ends(5, 1.5e-3, 3.0, false),
            Axis::graded(6, 6e-4, 2.0, false),
        );
        let d = Discretisation::new(grid, closures(paper), gravity(25.0), true, &harmonic());
        assert!(d.harmonic_pressure);
        check(&d, &format!("graded box, harmonic P, paper {paper}"));
    }
    let grid = Grid::solid(
        Axis::graded_both_ends(3, 9e-4, 2.0, false),
        Axis::graded(5, 5e-4, 2.0, false),
        Axis::uniform(3, 9e-4, true),
    );
    let d = Discretisation::new(grid, closures(false), gravity(25.0), true, &harmonic());
    check(&d, "3-D box, harmonic P");
}

/// A 3-D box (the z-faces and z-fluxes, the edges along x and y, the
/// six-component strain norm): walls in x and z, graded in x and y, and a
/// z periodic over three cells, for both closure sets.
#[test]
fn three_d_jacobian_matches_finite_differences() {
    for (paper, periodic_z) in [(false, false), (true, false), (false, true)] {
        let z = if periodic_z {
            Axis::uniform(3, 9e-4, true)
        } else {
            Axis::graded_both_ends(3, 9e-4, 2.0, false)
        };
        let grid = Grid::solid(
            Axis::graded_both_ends(3, 9e-4, 2.0, false),
            Axis::graded(5, 5e-4, 2.0, false),
            z,
        );
        let d = tilted(grid, closures(paper));
        assert_eq!(d.layout.nv, 10);
        let what = format!("3-D box, paper {paper}, periodic z {periodic_z}");
        check(&d, &what);
    }
}

/// Under gravity along y only, a 3-D box whose x and z axes are the same is
/// symmetric under swapping x and z: the residual of the swapped state is
/// the swapped residual (u_x ↔ u_z, cell (i, j, k) ↔ (k, j, i)), to
/// round-off, on a random state with flow along both axes. Every z-operator
/// (z-faces, z-fluxes, z-advection, the (x, z) and (y, z) edges, D_zz) is
/// checked against its x counterpart with nonzero values, walled and
/// periodic, for both closure sets; the Jacobian test checks their
/// derivatives.
#[test]
fn a_3d_box_is_symmetric_under_swapping_x_and_z() {
    for (paper, periodic, numerics) in [
        (false, false, Numerics::default()),
        (true, false, Numerics::default()),
        (false, true, Numerics::default()),
        (false, false, harmonic()),
    ] {
        let axis = || {
            if periodic {
                Axis::uniform(3, 9e-4, true)
            } else {
                Axis::graded_both_ends(3, 9e-4, 2.0, false)
            }
        };
        let grid = Grid::solid(axis(), Axis::graded(5, 5e-4, 2.0, false), axis());
        let d = Discretisation::new(grid, closures(paper), [0.0, -9.81], true, &numerics);
        let l = d.layout;
        let swap = |v: &[f64]| -> Vec<f64> {
            let mut out = vec![0.0; v.len()];
            for j in 0..l.ny {
                for k in 0..l.nz {
                    for i in 0..l.nx {
                        for var in 0..l.nv {
                            let to = match var {
                                US => WS,
                                UF => WF,
                                WS => US,
                                WF => UF,
                                other => other,
                            };
                            out[l.idx_at((k, j, i), to)] = v[l.idx_at((i, j, k), var)];
                        }
                    }
                }
            }
            out
        };
        let x = state(&d);
        let xs = swap(&x);
        let (_, _, r, _) = assembled(&d, &x);
        let (_, _, rs, _) = assembled(&d, &xs);
        let expected = swap(&r);
        // Each slot's residuals on the scale of its largest one.
        let big: Vec<f64> = (0..l.nv)
            .map(|var| {
                (var..r.len())
                    .step_by(l.nv)
                    .map(|k| r[k].abs())
                    .fold(1e-300, f64::max)
            })
            .collect();
        let mut worst = (0.0f64, 0);
        for k in 0..r.len() {
            let e = (rs[k] - expected[k]).abs() / big[k % l.nv];
            if e > worst.0 {
                worst = (e, k);
            }
        }
        let (c, j, var) = l.locate(worst.1);
        let what = format!("paper {paper}, periodic {periodic}");
        eprintln!(
            "{what}: worst {:e} in {} of column {c}, row {j}",
            worst.0, NAMES[var]
        );
        assert!(
            worst.0 < 1e-11,
            "{what}: {} of column {c}, row {j}: {} against the swapped {} ({:e})",
            NAMES[var],
            rs[worst.1],
            expected[worst.1],
            worst.0
        );
    }
}

/// A residual assembled over a window of rows equals, bit for bit, the full
/// residual in the unknowns of those rows (the line search relies on it).
#[test]
fn windowed_residual_equals_full_residual_in_its_rows() {
    use dilatant::solver::lin::NoJacobian;
    let grids = [
        Grid::column(16, 1.6e-3, 2.0, 3e-4),
        Grid::plane(Axis::uniform(3, 6e-4, false), Axis::uniform(9, 6e-4, false)),
        Grid::solid(
            Axis::uniform(3, 6e-4, false),
            Axis::uniform(9, 6e-4, false),
            Axis::uniform(2, 4e-4, false),
        ),
        Grid::solid(
            Axis::uniform(2, 6e-4, true),
            Axis::uniform(9, 6e-4, false),
            Axis::uniform(3, 6e-4, true),
        ),
    ];
    for grid in grids {
        let ny = grid.ny();
        let d = tilted(grid, closures(false));
        let x = state(&d);
        let bdf = Bdf {
            c0: 150.0,
            hist: x.iter().map(|v| -140.0 * v).collect(),
        };
        let mut ws = Workspace::new(&d.grid);
        d.freeze_viscosity(&x, &mut ws);
        let mut full = vec![0.0; d.len()];
        d.assemble(&x, &bdf, &mut ws, &mut full, &mut NoJacobian);
        let l = d.layout;
        for rows in [
            0..1,
            0..3,
            2..5,
            ny / 2 - 1..ny / 2 + 2,
            ny - 3..ny,
            ny - 1..ny,
        ] {
            // Leave the workspace holding another state's quantities, so
            // that the window must compute everything its rows read.
            let other: Vec<f64> = x.iter().map(|v| 1.1 * v).collect();
            let mut scratch = vec![0.0; d.len()];
            d.assemble(&other, &bdf, &mut ws, &mut scratch, &mut NoJacobian);
            let mut part = vec![f64::NAN; d.len()];
            d.assemble_rows(&x, &bdf, &mut ws, &mut part, &mut NoJacobian, rows.clone());
            for j in rows.clone() {
                for i in 0..l.columns() {
                    for (var, name) in NAMES.iter().enumerate().take(l.nv) {
                        let k = l.idx(i, j, var);
                        assert_eq!(
                            part[k].to_bits(),
                            full[k].to_bits(),
                            "{name} in column {i} of row {j}, window {rows:?}: {} vs {}",
                            part[k],
                            full[k]
                        );
                    }
                }
            }
        }
    }
}

/// The rows of grain-free fluid are linear in the velocities and p where
/// `Closures::clear_fluid_is_linear` says so (SedFoam's drag vanishes with
/// φ), and not with the paper's drag (its inertial part stays at φ = 0):
/// the solver models those rows' residual along a Newton update as linear
/// only in the first case (src/solver/stepper.rs, `assemble_jacobian`).
/// Checked: r(x + δ) - r(x) - J δ in the momentum, mass and mixture rows of
/// the clear-fluid cells, for ghost velocity changes of 1e-3 m/s.
#[test]
fn clear_fluid_rows_are_linear_where_the_closures_say_so() {
    for paper in [false, true] {
        let grid = Grid::column(12, 1.2e-3, 1.0, 3e-4);
        let c = closures(paper);
        assert_eq!(c.clear_fluid_is_linear(), !paper);
        let d = tilted(grid, c);
        let (l, n) = (d.layout, d.len());
        let mut x = state(&d);
        // Clear fluid from row 9 up (the bed of `state` ends at row 8).
        let clear = 9..l.ny;
        for j in clear.clone() {
            x[l.idx(0, j, PHI)] = 0.0;
            x[l.idx(0, j, P_SS)] = 0.0;
        }
        let (bdf, mut ws, r, jac) = assembled(&d, &x);
        // Change the velocities and p of the rows above the bed's top two.
        let mut delta = vec![0.0; n];
        for j in 11..l.ny {
            for (var, size) in [(US, 1e-3), (UF, -2e-3), (VS, 1e-4), (VF, -2e-4), (P, 1.0)] {
                if !l.is_dummy(0, j, var) {
                    delta[l.idx(0, j, var)] = size * (1.0 + 0.1 * j as f64);
                }
            }
        }
        let xd: Vec<f64> = x.iter().zip(&delta).map(|(a, b)| a + b).collect();
        let mut rd = vec![0.0; n];
        let mut none = dilatant::solver::lin::NoJacobian;
        d.assemble(&xd, &bdf, &mut ws, &mut rd, &mut none);
        let mut worst = 0.0f64;
        for j in clear.clone().skip(1) {
            for var in [PHI, P, US, UF, VS, VF] {
                let i = l.idx(0, j, var);
                let row_max = (0..n).map(|k| jac.a[i * n + k].abs()).fold(0.0, f64::max);
                let jd: f64 = (0..n).map(|k| jac.a[i * n + k] * delta[k]).sum();
                let err = (rd[i] - r[i] - jd).abs() / row_max.max(1e-300);
                worst = worst.max(err);
            }
        }
        eprintln!("paper {paper}: {worst:e}");
        if paper {
            assert!(
                worst > 1e-6,
                "paper drag: nonlinearity {worst:e}, expected some"
            );
        } else {
            assert!(
                worst < 1e-12,
                "sedfoam: nonlinearity {worst:e} in clear fluid"
            );
        }
    }
}

/// On an x-uniform state a periodic row of columns has the column's
/// residual and Jacobian: the general path (x-fluxes, x-stresses, corner
/// stresses) against the flat-x shortcut, row by row, both closure sets.
#[test]
fn a_periodic_row_of_columns_has_the_column_residual_and_jacobian() {
    use dilatant::simulation::tile_column;
    // The harmonic pressure along the bed is the linear one between equal
    // cells: the row is the column with either.
    for (paper, numerics) in [
        (false, Numerics::default()),
        (true, Numerics::default()),
        (false, harmonic()),
        (true, harmonic()),
    ] {
        let column = tilted(Grid::column(12, 1.2e-3, 1.0, 3e-4), closures(paper));
        let wide = Discretisation::new(
            Grid::plane(
                Axis::uniform(3, 9e-4, true),
                Axis::uniform(12, 1.2e-3, false),
            ),
            closures(paper),
            gravity(25.0),
            true,
            &numerics,
        );
        let (lc, lw) = (column.layout, wide.layout);
        let xc = state(&column);
        let xw = tile_column(&lc, &xc, &lw);
        let (_, _, rc, jc) = assembled(&column, &xc);
        let bdf_w = Bdf {
            c0: 1.5 / 0.01,
            hist: xw.iter().map(|v| -1.4 / 0.01 * v).collect(),
        };
        let mut ws = Workspace::new(&wide.grid);
        wide.freeze_viscosity(&xw, &mut ws);
        let n = wide.len();
        let mut rw = vec![0.0; n];
        let mut jw = Dense {
            n,
            a: vec![0.0; n * n],
        };
        wide.assemble(&xw, &bdf_w, &mut ws, &mut rw, &mut jw);
        let nc = column.len();
        // A direction uniform in x: J_w tile(v) = tile(J_c v).
        let v: Vec<f64> = (0..nc)
            .map(|k| ((k * 37 % 11) as f64 - 5.0) * 1e-3)
            .collect();
        let vw = tile_column(&lc, &v, &lw);
        let jv_c: Vec<f64> = (0..nc)
            .map(|r| (0..nc).map(|c| jc.a[r * nc + c] * v[c]).sum())
            .collect();
        let jv_w: Vec<f64> = (0..n)
            .map(|r| (0..n).map(|c| jw.a[r * n + c] * vw[c]).sum())
            .collect();
        for j in 0..lc.ny {
            for (var, name) in NAMES.iter().enumerate().take(lc.nv) {
                let kc = lc.idx(0, j, var);
                let row_max = (0..nc)
                    .map(|c| jc.a[kc * nc + c].abs())
                    .fold(1e-300, f64::max);
                for i in 0..lw.nx {
                    // The column's top cell holds the pressure datum (p = 0
                    // replaces its mixture equation); the row's datum is its
                    // cell (0, ny-1) alone, the other top cells keep theirs.
                    let datum = var == P && j + 1 == lc.ny && i > 0;
                    if lw.is_dummy(i, j, var) || datum {
                        continue;
                    }
                    let kw = lw.idx(i, j, var);
                    let what = format!(
                        "{}: {} row of cell ({i}, {j})",
                        if paper { "paper" } else { "sedfoam" },
                        name
                    );
                    let scale = rc[kc].abs().max(row_max * 1e-6);
                    assert!(
                        (rw[kw] - rc[kc]).abs() <= 1e-12 * scale,
                        "{what}: residual {} against the column's {}",
                        rw[kw],
                        rc[kc]
                    );
                    // Round-off of a sum is relative to the sum of its terms.
                    let scale: f64 = (0..nc).map(|c| (jc.a[kc * nc + c] * v[c]).abs()).sum();
                    assert!(
                        (jv_w[kw] - jv_c[kc]).abs() <= 1e-12 * scale,
                        "{what}: J v {} against the column's {}",
                        jv_w[kw],
                        jv_c[kc]
                    );
                }
            }
        }
    }
}

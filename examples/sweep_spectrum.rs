//! Developer study of the box's linear solver (docs/NUMERICS.md §12, "What
//! the sweep leaves"): the dense Hele-Shaw box on N graded columns is run
//! to T s after the tilt, and one Newton system there is taken apart.
//! Printed: GMRES iterations on the column sweep, and to looser
//! tolerances with the solve's time; the Ritz values of the
//! preconditioned operator R A M⁻¹ after as many Arnoldi steps (at most
//! 40: past convergence the Krylov space holds only round-off); for the three
//! smallest and the two largest, the shape of the direction M⁻¹ y (the
//! pore pressure's column means along x, its profile through the middle
//! column and through column 0, which holds the pressure datum).
//!
//! `cargo run --release --example sweep_spectrum -- [N [T]]` (N = 90,
//! T = 2 by default; ~1 min at 90 columns).

use dilatant::case::Case;
use dilatant::linalg::{Method, SparseLu};
use dilatant::simulation::Simulation;
use dilatant::solver::discretisation::{Bdf, Workspace};
use dilatant::solver::layout::P;

const MAX_ARNOLDI_STEPS: usize = 40;

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let nx: usize = args.get(1).map_or(90, |a| a.parse().expect("N columns"));
    let t0: f64 = args.get(2).map_or(2.0, |a| a.parse().expect("T seconds"));
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/cases/hele-shaw/hele-shaw_0.592.toml"
    );
    let src = std::fs::read_to_string(path).expect("the shipped dense box");
    let case = Case::parse(&src, path, "box", &[format!("mesh.cells_x={nx}")]).expect("case");
    let sim = Simulation::new(case);
    let mut s = sim.stepper_at_tilt().expect("the box at the tilt");
    while s.t < t0 {
        s.step(f64::INFINITY).expect("the box steps");
    }

    // The Newton system of a first-order step of the last step's size.
    let h = s.last_step();
    let d = &s.disc;
    let l = d.layout;
    let n = d.len();
    let bdf = Bdf {
        c0: 1.0 / h,
        hist: s.x.iter().map(|v| -v / h).collect(),
    };
    let mut ws = Workspace::new(&d.grid);
    d.freeze_viscosity(&s.x, &mut ws);
    let method = Method::Columns {
        nx: l.nx,
        ny: l.ny,
        tolerance: 1e-10,
        max_iterations: 300,
    };
    let mut a = SparseLu::new(n, method);
    let mut r = vec![0.0; n];
    d.assemble(&s.x, &bdf, &mut ws, &mut r, &mut a);
    let b: Vec<f64> = r.iter().map(|v| -v).collect();
    println!(
        "{nx} × {} box at t = {:.3} s, h = {h:.3} s, {n} unknowns",
        l.ny, s.t
    );
    let mut x = b.clone();
    a.solve(&mut x).expect("GMRES");
    let iterations = a.stats.krylov_iterations;
    println!("GMRES on the sweep: {iterations} iterations");
    // The same system to looser tolerances, each solve timed on a second
    // assembly into the settled pattern.
    for tolerance in [1e-10, 1e-8, 1e-6, 1e-4] {
        let loose = Method::Columns {
            nx: l.nx,
            ny: l.ny,
            tolerance,
            max_iterations: 300,
        };
        let mut c = SparseLu::new(n, loose);
        let mut y = b.clone();
        d.assemble(&s.x, &bdf, &mut ws, &mut r, &mut c);
        c.solve(&mut y).expect("GMRES");
        c.clear();
        c.stats = Default::default();
        d.assemble(&s.x, &bdf, &mut ws, &mut r, &mut c);
        let mut y = b.clone();
        let clock = std::time::Instant::now();
        c.solve(&mut y).expect("GMRES");
        println!(
            "  to {tolerance:e}: {} iterations, {:.1} ms",
            c.stats.krylov_iterations,
            clock.elapsed().as_secs_f64() * 1e3
        );
    }

    // Arnoldi on R A M⁻¹ from R b, keeping the directions M⁻¹ v_k.
    let mut z = vec![0.0; n];
    a.column_sweep(&b, &mut z).expect("sweep");
    let rs = a.row_scale().to_vec();
    let r0: Vec<f64> = b.iter().zip(&rs).map(|(v, s)| v * s).collect();
    let beta = dot(&r0, &r0).sqrt();
    let mut basis = vec![r0.iter().map(|v| v / beta).collect::<Vec<f64>>()];
    let mut dirs = Vec::new();
    let m = iterations.clamp(8, MAX_ARNOLDI_STEPS);
    let mut hess = faer::Mat::<f64>::zeros(m, m);
    let mut w = vec![0.0; n];
    for k in 0..m {
        let unscaled: Vec<f64> = basis[k].iter().zip(&rs).map(|(v, s)| v / s).collect();
        let mut zk = vec![0.0; n];
        a.column_sweep(&unscaled, &mut zk).expect("sweep");
        a.multiply(&zk, &mut w);
        for (wi, s) in w.iter_mut().zip(&rs) {
            *wi *= s;
        }
        for (i, v) in basis.iter().enumerate() {
            let c = dot(&w, v);
            hess[(i, k)] = c;
            for (wi, vi) in w.iter_mut().zip(v) {
                *wi -= c * vi;
            }
        }
        let norm = dot(&w, &w).sqrt();
        if k + 1 < m {
            hess[(k + 1, k)] = norm;
        }
        basis.push(w.iter().map(|v| v / norm).collect());
        dirs.push(zk);
    }
    let eigen = hess.eigen().expect("Ritz values");
    let values = eigen.S();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&p, &q| values[p].norm().total_cmp(&values[q].norm()));
    let show = |ks: &[usize]| -> String {
        let v: Vec<String> = ks
            .iter()
            .map(|&k| format!("{:.3}{:+.3}i", values[k].re, values[k].im))
            .collect();
        v.join(" ")
    };
    println!(
        "Ritz values after {m} Arnoldi steps, smallest: {}",
        show(&order[..8])
    );
    println!("Ritz values, largest: {}", show(&order[m - 4..]));

    for &k in order.iter().take(3).chain(order.iter().rev().take(2)) {
        let mut y = vec![0.0; n];
        for (i, zi) in dirs.iter().enumerate() {
            let c = eigen.U()[(i, k)].re;
            for (yk, zk) in y.iter_mut().zip(zi) {
                *yk += c * zk;
            }
        }
        let mean: Vec<f64> = (0..l.nx)
            .map(|i| (0..l.ny).map(|j| y[l.idx(i, j, P)]).sum::<f64>() / l.ny as f64)
            .collect();
        let big = mean.iter().fold(0.0f64, |acc, v| acc.max(v.abs()));
        let every = (l.nx / 15).max(1);
        let along: Vec<String> = (0..l.nx)
            .step_by(every)
            .map(|i| format!("{:+.2}", mean[i] / big))
            .collect();
        let mid: Vec<f64> = (0..l.ny).map(|j| y[l.idx(l.nx / 2, j, P)]).collect();
        let top = mid.iter().fold(0.0f64, |acc, v| acc.max(v.abs()));
        let through: Vec<String> = (0..l.ny)
            .step_by(3)
            .map(|j| format!("{:+.2}", mid[j] / top))
            .collect();
        println!("λ = {:.3}{:+.3}i", values[k].re, values[k].im);
        let datum: Vec<String> = (0..l.ny)
            .step_by(3)
            .map(|j| format!("{:+.2}", y[l.idx(0, j, P)] / top))
            .collect();
        println!(
            "  p, column means along x (every {every} columns): {}",
            along.join(" ")
        );
        println!(
            "  p through column {} (every 3rd row from the floor): {}",
            l.nx / 2,
            through.join(" ")
        );
        println!(
            "  p through column 0, the datum's (same scale): {}",
            datum.join(" ")
        );
    }
}

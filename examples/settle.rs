use dilatant::closures::Closures;
use dilatant::mesh::Grid;
use dilatant::solver::discretisation::Discretisation;
use dilatant::solver::init::{Suspension, bed_height_and_phi, state_from_rows, static_bed};
use dilatant::solver::layout::{P, PHI, VS};
use dilatant::solver::stepper::{Stepper, StepperOptions};

fn main() {
    let ny: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(250);
    let tol: f64 = std::env::args()
        .nth(2)
        .map(|s| s.parse().unwrap())
        .unwrap_or(1e-4);
    let grid = Grid::column(ny, 0.03, 1.0, 3e-4);
    let c = Closures::montella2021();
    let disc = Discretisation::new(grid.clone(), c.clone(), [0.0, -9.81], false, 1.0);
    let rows = Suspension::MONTELLA2021.profile(&grid, 3.05e-3);
    let x0 = state_from_rows(&disc.layout, &rows, 0.575);
    let opts = StepperOptions {
        tolerance: tol,
        ..Default::default()
    };
    let mut s = Stepper::new(disc, opts, 0.0, x0);
    let t0 = std::time::Instant::now();
    let mut next = 1.0;
    while s.t < 200.0 {
        let h = s.step(200.0 - s.t).unwrap_or_else(|e| panic!("{e}"));
        let _ = h;
        if s.t >= next - 1e-12 {
            let l = s.disc.layout;
            let phi: Vec<f64> = (0..ny).map(|j| s.x[l.idx(0, j, PHI)]).collect();
            let (h0, phi0) = bed_height_and_phi(&grid, &phi, 0.55);
            let vmax = (0..ny)
                .map(|j| s.x[l.idx(0, j, VS)].abs())
                .fold(0.0, f64::max);
            println!(
                "wall {:6.2} t {:7.2} dt {:.2e} steps {} newton {} rej {}/{} h0 {:.5} phi0 {:.5} p0 {:8.4} vmax {:.2e}",
                t0.elapsed().as_secs_f64(),
                s.t,
                s.dt,
                s.stats.steps,
                s.stats.newton_iterations,
                s.stats.rejected_error,
                s.stats.rejected_newton,
                h0,
                phi0,
                s.x[l.idx(0, 0, P)],
                vmax
            );
            next *= 1.5;
        }
    }
    println!("wall {:.3} s, {:?}", t0.elapsed().as_secs_f64(), s.stats);
    let l = s.disc.layout;
    let phi: Vec<f64> = (0..ny).map(|j| s.x[l.idx(0, j, PHI)]).collect();
    let stat = static_bed(&grid, &c, 0.575, 3.05e-3, 9.81);
    let diff = phi
        .iter()
        .zip(&stat)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    println!("max |phi_settled - phi_static| = {diff:e}");
    let top = (0..ny).rev().find(|&j| phi[j] > 0.01).unwrap();
    for j in top.saturating_sub(4)..=top + 1 {
        println!(
            "  j {j} settled {:.6} static {:.6} pss {:.2e}",
            phi[j],
            stat[j],
            s.x[l.idx(0, j, 3)]
        );
    }
}

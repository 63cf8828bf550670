use dilatant::closures::Closures;
use dilatant::mesh::Grid;
use dilatant::solver::discretisation::Discretisation;
use dilatant::solver::init::{bed_height_and_phi, state_from_rows, static_bed};
use dilatant::solver::layout::{P, PHI, US};
use dilatant::solver::stepper::{Stepper, StepperOptions};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let phi_pl: f64 = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(0.575);
    let ny: usize = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(250);
    let tol: f64 = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(1e-4);
    let t_end: f64 = args.get(4).map(|s| s.parse().unwrap()).unwrap_or(600.0);
    let grid = Grid::column(ny, 0.03, 1.0, 3e-4);
    let c = Closures::montella2021();
    let th = 25f64.to_radians();
    let disc = Discretisation::new(
        grid.clone(),
        c.clone(),
        [9.81 * th.sin(), -9.81 * th.cos()],
        true,
        1.0,
    );
    let rows = static_bed(&grid, &c, phi_pl, 3.05e-3, 9.81);
    let (h0, phi0) = bed_height_and_phi(&grid, &rows, 0.55);
    println!("h0 {h0} phi0 {phi0}");
    let x0 = state_from_rows(&disc.layout, &rows, phi_pl);
    let opts = StepperOptions {
        tolerance: tol,
        ..Default::default()
    };
    let mut s = Stepper::new(disc, opts, 0.0, x0);
    let t0 = std::time::Instant::now();
    let mut next = 0.1;
    let l = s.disc.layout;
    let sd = (1.6e-4f64 / 9.81).sqrt();
    let vg = (9.81f64 * 1.6e-4).sqrt();
    while s.t < t_end {
        if let Err(e) = s.step(t_end - s.t) {
            println!("FAILED: {e}");
            break;
        }
        if s.t >= next - 1e-12 {
            let phi: Vec<f64> = (0..ny).map(|j| s.x[l.idx(0, j, PHI)]).collect();
            let (h, phib) = bed_height_and_phi(&grid, &phi, 0.55);
            let top = (0..ny).rev().find(|&j| phi[j] > 0.55).unwrap();
            println!(
                "wall {:6.2} t {:8.2} t* {:8.0} dt {:.2e} steps {} nwt {} rej {}/{} h {:.5} phib {:.5} v* {:.5} p0 {:8.4} ",
                t0.elapsed().as_secs_f64(),
                s.t,
                s.t / sd,
                s.dt,
                s.stats.steps,
                s.stats.newton_iterations,
                s.stats.rejected_error,
                s.stats.rejected_newton,
                h,
                phib,
                s.x[l.idx(0, top, US)] / vg,
                s.x[l.idx(0, 0, P)]
            );
            next *= 1.25;
        }
    }
    println!("wall {:.3} s, {:?}", t0.elapsed().as_secs_f64(), s.stats);
    let c = &s.disc.closures;
    for j in 38..48 {
        let b = l.idx(0, j, 0);
        let pc = c.contact_pressure(s.x[b], s.x[b + 2]).value;
        println!(
            "j {j} phi {:.5} phi_pl {:.5} pc {:.3e} pss {:.3e} p {:.4} us {:.4e} vs(top) {:.3e} vf {:.3e}",
            s.x[b],
            s.x[b + 2],
            pc,
            s.x[b + 3],
            s.x[b + 1],
            s.x[b + 4],
            s.x[b + 6],
            s.x[b + 7]
        );
    }
}
// dump helper appended for debugging

//! Developer micro-benchmark: one assembly and one assembly + linear solve
//! of the 250-cell column. `cargo run --release --example microbench`.

use dilatant::closures::Closures;
use dilatant::linalg::{BlockBanded, LinearSolver};
use dilatant::mesh::Grid;
use dilatant::numerics::Numerics;
use dilatant::solver::discretisation::{Bdf, Discretisation, Workspace};
use dilatant::solver::init::{state_from_rows, static_bed};
use dilatant::solver::lin::NoJacobian;

fn main() {
    let grid = Grid::column(250, 0.03, 1.0, 3e-4);
    let c = Closures::montella2021();
    let d = Discretisation::new(
        grid.clone(),
        c.clone(),
        [4.146, -8.89],
        true,
        &Numerics::default(),
    );
    let rows = static_bed(&grid, &c, 0.575, 3.05e-3, 9.81);
    let x = state_from_rows(&d.layout, &rows, 0.575);
    let bdf = Bdf {
        c0: 100.0,
        hist: x.iter().map(|v| -100.0 * v).collect(),
    };
    let mut ws = Workspace::new(&grid);
    let mut r = vec![0.0; d.len()];
    let mut lin = LinearSolver::Column(Box::new(BlockBanded::new(250)));
    let n = 2000;
    let t = std::time::Instant::now();
    for _ in 0..n {
        lin.clear();
        d.assemble(&x, &bdf, &mut ws, &mut r, &mut lin);
    }
    let ta = t.elapsed().as_secs_f64() / n as f64;
    let t = std::time::Instant::now();
    for _ in 0..n {
        d.assemble(&x, &bdf, &mut ws, &mut r, &mut NoJacobian);
    }
    let tr = t.elapsed().as_secs_f64() / n as f64;
    let t = std::time::Instant::now();
    for _ in 0..n {
        lin.clear();
        d.assemble(&x, &bdf, &mut ws, &mut r, &mut lin);
        let mut b = r.clone();
        lin.solve(&mut b).unwrap();
    }
    let tb = t.elapsed().as_secs_f64() / n as f64;
    println!(
        "residual {:.1} us, assemble {:.1} us, assemble+solve {:.1} us",
        tr * 1e6,
        ta * 1e6,
        tb * 1e6
    );
}

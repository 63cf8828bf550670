//! The steady-flow references of docs/MODEL.md §8 for both closure sets and both
//! rheology presets over a range of slopes: the closed form (φ = φ_∞ at
//! every depth) and the flow in the column (src/steady.rs: φ_pl clip and
//! top wall), and where the clip binds. `cargo run --release --example steady_reference`.

use dilatant::case::Case;
use dilatant::simulation::Simulation;
use dilatant::steady::{steady_flow, steady_state};

fn main() {
    println!(
        "closures preset         slope  u_closed [m/s]  u_column [m/s]  diff     pinned  phi_inf  phi_bottom  wall [Pa]"
    );
    for closures in ["sedfoam", "paper"] {
        for preset in ["montella2021", "chevremont2019"] {
            for slope in [22.0, 23.0, 24.0, 25.0, 26.0, 27.0, 28.0, 30.0] {
                let sets = [
                    format!("closures={closures}"),
                    format!("rheology.preset={preset}"),
                    format!("physics.slope_deg={slope}"),
                ];
                let case = Case::parse("", "steady", "steady", &sets).expect("valid case");
                let c = Simulation::new(case).closures;
                let Some(s) = steady_state(&c, slope, 9.81, 3.05e-3) else {
                    println!("{closures:8} {preset:15} {slope:5}  below yield");
                    continue;
                };
                let f =
                    steady_flow(&c, slope, 9.81, 3.05e-3, Some(0.03), 2000).expect("above yield");
                println!(
                    "{closures:8} {preset:15} {slope:5}  {:.6e}    {:.6e}    {:+.3}%  {:5.1}%  {:.4}   {:.4}      {:.2e}",
                    s.u_surf,
                    f.u_surf,
                    100.0 * (f.u_surf / s.u_surf - 1.0),
                    100.0 * f.clipped_fraction,
                    s.phi,
                    f.phi_bottom,
                    f.wall_stress
                );
            }
        }
    }
}

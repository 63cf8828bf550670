//! Helpers shared by the integration tests.

use dilatant::case::Case;
use dilatant::simulation::{Outcome, Silent, Simulation};

/// Runs the paper's reference case with `sets` overrides to its end;
/// panics if it stops early.
pub fn run(sets: &[&str]) -> (Simulation, Outcome) {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let case = Case::parse("", "test", "test", &sets).expect("valid case");
    let sim = Simulation::new(case);
    let out = sim.run(&mut Silent).expect("runs");
    assert!(out.stopped.is_none(), "stopped: {:?}", out.stopped);
    (sim, out)
}

//! The long sweep over the accepted parameter space: random 600 s cases on
//! the default mesh, two at a time; every accepted case must finish and
//! keep the invariants of `dilatant::sampling::stress_run`.
//!
//! `cargo run --release --example stress -- [RUNS] [SEED]` (default 300
//! runs, seed 1). Prints one line per case and a summary: failures, the
//! median and largest Newton iterations, and the slowest case.

use dilatant::sampling::{Rng, Scope, StressFailure, parallel_map, random_case, stress_run};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let runs: usize = args.get(1).and_then(|v| v.parse().ok()).unwrap_or(300);
    let seed: u64 = args.get(2).and_then(|v| v.parse().ok()).unwrap_or(1);
    let mut rng = Rng::new(seed);
    let cases: Vec<Vec<String>> = (0..runs)
        .map(|_| random_case(&mut rng, Scope::FULL))
        .collect();
    let results: Vec<(usize, Result<_, StressFailure>)> = parallel_map(&cases, 2, |k, sets| {
        let r = stress_run(sets);
        match &r {
            Ok(run) => println!(
                "{k:4} ok {:6} steps {:7} its {:7.2} s  {}",
                run.steps,
                run.newton_iterations,
                run.wall_seconds,
                sets.join(" ")
            ),
            Err(StressFailure::Rejected(m)) => {
                println!(
                    "{k:4} rejected: {}  {}",
                    m.lines().next().unwrap_or(""),
                    sets.join(" ")
                )
            }
            Err(StressFailure::Failed(m)) => {
                println!("{k:4} FAILED: {m}  {}", sets.join(" "))
            }
        }
        (k, r)
    });
    let ok: Vec<_> = results
        .iter()
        .filter_map(|(k, r)| r.as_ref().ok().map(|r| (k, r)))
        .collect();
    let failed: Vec<_> = results
        .iter()
        .filter(|(_, r)| matches!(r, Err(StressFailure::Failed(_))))
        .collect();
    let rejected = results.len() - ok.len() - failed.len();
    let mut its: Vec<usize> = ok.iter().map(|(_, r)| r.newton_iterations).collect();
    its.sort_unstable();
    let median = its.get(its.len() / 2).copied().unwrap_or(0);
    println!(
        "\n{} cases: {} finished, {} rejected up front, {} failed",
        results.len(),
        ok.len(),
        rejected,
        failed.len()
    );
    if let Some((k, worst)) = ok.iter().max_by_key(|(_, r)| r.newton_iterations) {
        println!(
            "Newton iterations: median {median}, largest {} ({:.1}x the median) in case {k}: {}",
            worst.newton_iterations,
            worst.newton_iterations as f64 / median.max(1) as f64,
            worst.sets.join(" ")
        );
    }
    if let Some((k, slow)) = ok
        .iter()
        .max_by(|a, b| a.1.wall_seconds.total_cmp(&b.1.wall_seconds))
    {
        println!("slowest: case {k}, {:.1} s", slow.wall_seconds);
    }
    if !failed.is_empty() {
        std::process::exit(1);
    }
}

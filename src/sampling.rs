//! Random cases drawn from the space the validation accepts, for the
//! stress tests (`tests/stress.rs`) and the long sweep
//! (`cargo run --release --example stress`): every case the validation
//! accepts must run to its end.
//!
//! A case is a list of `--set` overrides of the paper's reference case. The
//! generator is a seeded SplitMix64, so a seed gives the same cases on
//! every machine and build.

/// SplitMix64: a small, well-mixed, seedable generator.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Log-uniform in [lo, hi).
    pub fn log_uniform(&mut self, lo: f64, hi: f64) -> f64 {
        (lo.ln() + (hi.ln() - lo.ln()) * self.unit()).exp()
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }

    /// One of `items`.
    pub fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[(self.next_u64() % items.len() as u64) as usize]
    }
}

/// How large the sampled cases are.
#[derive(Clone, Copy, Debug)]
pub struct Scope {
    /// Simulated time after the tilt \[s\].
    pub end: f64,
    /// Cell counts to draw from.
    pub cells: &'static [usize],
    /// Longest settling stage \[s\] of a settled start.
    pub settle_time: f64,
}

impl Scope {
    /// Short runs on coarse meshes (the default tests).
    pub const QUICK: Scope = Scope {
        end: 40.0,
        cells: &[125],
        settle_time: 30.0,
    };
    /// The paper's 600 s on the default mesh (the long sweep).
    pub const FULL: Scope = Scope {
        end: 600.0,
        cells: &[250],
        settle_time: 200.0,
    };
}

/// The overrides of one random case of the accepted space: both closure
/// sets and rheology presets, slope, φ0 or φ_pl0, K1, K2, the permeability
/// factor, ν_max, the strain-rate norm, the δ clip, static or settled
/// start, graded meshes, and moderate changes of the material constants.
pub fn random_case(rng: &mut Rng, scope: Scope) -> Vec<String> {
    let mut sets = Vec::new();
    let mut set = |k: &str, v: String| sets.push(format!("{k}={v}"));
    let paper = rng.chance(0.5);
    set("closures", if paper { "paper" } else { "sedfoam" }.into());
    let preset = *rng.pick(&["montella2021", "chevremont2019"]);
    set("rheology.preset", preset.into());
    set(
        "physics.slope_deg",
        format!("{:.3}", rng.uniform(0.0, 40.0)),
    );
    if rng.chance(0.5) {
        set("bed.phi0", format!("{:.4}", rng.uniform(0.556, 0.598)));
    } else {
        set("bed.phi_pl0", format!("{:.4}", rng.uniform(0.48, 0.585)));
    }
    set(
        "dilatancy.k1",
        format!("{:.4e}", rng.log_uniform(0.04, 10.0)),
    );
    let k2_max = if paper { 10.0 } else { 100.0 };
    set(
        "dilatancy.k2",
        format!("{:.4e}", rng.log_uniform(0.01, k2_max)),
    );
    set(
        "physics.permeability_factor",
        format!("{:.4e}", rng.log_uniform(0.1, 10.0)),
    );
    set(
        "physics.nu_max",
        format!("{:.4e}", rng.log_uniform(0.01, 10.0)),
    );
    if rng.chance(0.25) {
        set("physics.strain_rate", "deviatoric".into());
    }
    if rng.chance(0.2) {
        set(
            "dilatancy.delta_clip",
            format!("{:.3}", rng.uniform(0.05, 1.0)),
        );
    }
    if rng.chance(0.2) {
        set(
            "physics.nu_f",
            format!("{:.4e}", rng.log_uniform(3e-5, 3e-4)),
        );
    }
    if rng.chance(0.2) {
        set("physics.d", format!("{:.4e}", rng.log_uniform(8e-5, 3e-4)));
    }
    if rng.chance(0.2) {
        set(
            "contact.e_modulus",
            format!("{:.4e}", rng.log_uniform(0.05, 1.0)),
        );
    }
    if rng.chance(0.3) {
        set("bed.init", "settle".into());
        let t = rng.uniform(0.25 * scope.settle_time, scope.settle_time);
        set("bed.settle_time", format!("{t:.1}"));
    }
    set("mesh.cells_y", rng.pick(scope.cells).to_string());
    if rng.chance(0.3) {
        set("mesh.grading", format!("{:.3}", rng.log_uniform(0.5, 5.0)));
    }
    set("time.end", format!("{}", scope.end));
    set("time.profiles", "[]".into());
    sets
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_generator_is_seeded_and_uniform() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        assert_eq!(
            random_case(&mut a, Scope::QUICK),
            random_case(&mut b, Scope::QUICK)
        );
        // Mean and a decile of 1e5 draws within 5 standard errors.
        let mut r = Rng::new(1);
        let n = 100_000;
        let xs: Vec<f64> = (0..n).map(|_| r.unit()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        assert!(
            (mean - 0.5).abs() < 5.0 * 0.2887 / (n as f64).sqrt(),
            "{mean}"
        );
        let low = xs.iter().filter(|&&x| x < 0.1).count() as f64 / n as f64;
        assert!((low - 0.1).abs() < 5.0 * 0.3 / (n as f64).sqrt(), "{low}");
    }
}

/// What one stress run measured.
#[derive(Clone, Debug)]
pub struct StressRun {
    pub sets: Vec<String>,
    pub steps: usize,
    pub newton_iterations: usize,
    pub wall_seconds: f64,
    /// Largest relative change of the grain volume over the samples.
    pub volume_drift: f64,
    pub u_surf_final: f64,
}

/// Why a stress run does not count as a pass.
#[derive(Clone, Debug)]
pub enum StressFailure {
    /// The validation rejected the case up front (allowed: it says why).
    Rejected(String),
    /// An accepted case that did not finish, or broke an invariant.
    Failed(String),
}

/// Runs one case of overrides and checks the invariants every accepted
/// case must keep: it finishes, conserves grain volume to 1e-12, keeps φ
/// in [`crate::numerics::Numerics::phi_floor`], φ_rcp), and reports a surface velocity
/// within 5 % of the largest grain velocity among the cells with φ at
/// least half the column's largest φ.
pub fn stress_run(sets: &[String]) -> Result<StressRun, StressFailure> {
    use crate::case::Case;
    use crate::simulation::{Silent, Simulation};
    let case = Case::parse("", "stress", "stress", sets)
        .map_err(|e| StressFailure::Rejected(e.to_string()))?;
    let sim = Simulation::new(case);
    sim.plastic_fraction().map_err(StressFailure::Rejected)?;
    let start = std::time::Instant::now();
    let fail = |m: String| StressFailure::Failed(m);
    let out = sim.run(&mut Silent).map_err(|e| fail(e.to_string()))?;
    if let Some(stop) = &out.stopped {
        return Err(fail(format!("stopped: {stop:?}")));
    }
    let m0 = out.grain_volume_initial;
    let drift = out
        .samples
        .iter()
        .map(|s| ((s.grain_volume - m0) / m0).abs())
        .fold(0.0, f64::max);
    if drift > 1e-12 {
        return Err(fail(format!("grain volume drifts by {drift:e}")));
    }
    let rcp = sim.closures.contact.phi_rcp;
    // The settled bed at t = 0 comes from the settling stage's tolerance.
    let settle = crate::numerics::Numerics {
        tolerance: sim.case.bed.settle_tolerance,
        ..sim.case.solver.clone()
    };
    let floor = sim.case.solver.phi_floor().min(settle.phi_floor());
    for p in out.profiles.iter().chain([&out.final_profile]) {
        if let Some(phi) = p.phi.iter().find(|&&phi| !(floor..rcp).contains(&phi)) {
            return Err(fail(format!("φ = {phi} at t = {} s", p.t)));
        }
    }
    let last = out
        .samples
        .last()
        .ok_or_else(|| fail("no samples".into()))?;
    let u = last.u_surf.ok_or_else(|| fail("no bed surface".into()))?;
    let p = &out.final_profile;
    let phi_max = p.phi.iter().copied().fold(0.0, f64::max);
    let bed = p
        .phi
        .iter()
        .zip(&p.us_x)
        .filter(|(phi, _)| **phi >= 0.5 * phi_max)
        .filter_map(|(_, u)| *u)
        .fold(0.0f64, |a, b| a.max(b.abs()));
    if (u.abs() - bed).abs() > 0.05 * bed + 1e-12 {
        return Err(fail(format!(
            "u_surf {u:e} against the bed's largest grain velocity {bed:e}"
        )));
    }
    Ok(StressRun {
        sets: sets.to_vec(),
        steps: out.stats.steps + out.initial.settle_stats.steps,
        newton_iterations: out.stats.newton_iterations + out.initial.settle_stats.newton_iterations,
        wall_seconds: start.elapsed().as_secs_f64(),
        volume_drift: drift,
        u_surf_final: u,
    })
}

/// `f(k, &items[k])` for every item on `threads` threads, each taking the
/// next item when it is free; the results in the order of `items`.
pub fn parallel_map<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    f: impl Fn(usize, &T) -> R + Sync,
) -> Vec<R> {
    let next = std::sync::Mutex::new(0usize);
    let results = std::sync::Mutex::new(Vec::with_capacity(items.len()));
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(|| {
                loop {
                    let k = {
                        let mut n = next.lock().expect("no panic holds it");
                        *n += 1;
                        *n - 1
                    };
                    let Some(item) = items.get(k) else { break };
                    let r = f(k, item);
                    results.lock().expect("no panic holds it").push((k, r));
                }
            });
        }
    });
    let mut results = results.into_inner().expect("the threads have ended");
    results.sort_by_key(|(k, _)| *k);
    results.into_iter().map(|(_, r)| r).collect()
}

//! Developer diagnostics switched on by environment variables
//! (docs/NUMERICS.md §11), read once per process.

use std::sync::OnceLock;

/// Which diagnostics are on.
#[derive(Debug)]
pub struct Switches {
    /// `DILATANT_DEBUG_NEWTON=<t>`: Newton progress from simulated time t.
    pub newton_from: Option<f64>,
    /// `DILATANT_DEBUG_CELLS`: with the Newton progress, the cells around
    /// the largest update.
    pub cells: bool,
    /// `DILATANT_DEBUG_ERROR`: local error of every attempt.
    pub error: bool,
    /// `DILATANT_DEBUG_FAIL`: every failed Newton attempt.
    pub fail: bool,
    /// `DILATANT_DEBUG_GMRES`: iterations and residual of every GMRES solve.
    pub gmres: bool,
}

/// The switches, from the environment at first use.
pub fn switches() -> &'static Switches {
    static SWITCHES: OnceLock<Switches> = OnceLock::new();
    SWITCHES.get_or_init(|| {
        let on = |name: &str| std::env::var_os(name).is_some();
        Switches {
            newton_from: std::env::var("DILATANT_DEBUG_NEWTON")
                .ok()
                .and_then(|v| v.parse::<f64>().ok()),
            cells: on("DILATANT_DEBUG_CELLS"),
            error: on("DILATANT_DEBUG_ERROR"),
            fail: on("DILATANT_DEBUG_FAIL"),
            gmres: on("DILATANT_DEBUG_GMRES"),
        }
    })
}

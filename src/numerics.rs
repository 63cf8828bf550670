//! Every numerical setting of a run, in one place: the `[solver]` table of
//! a case file.
//!
//! The physics (closures, parameters) is in [`crate::closures`] and the
//! `[physics]`, `[rheology]`, `[dilatancy]`, `[contact]` tables; what is
//! here only decides how the equations are solved: the adaptive BDF2
//! integrator, Newton's method, and the regularisations the discretisation
//! adds where the model is degenerate (clear fluid, the bed surface).
//! docs/NUMERICS.md derives them and gives the measurements behind the
//! choices (section in brackets). Every value is echoed in `case.resolved.toml`.

use serde::{Deserialize, Serialize};

use crate::fmt::number;

/// Numerical settings (the `[solver]` table).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Numerics {
    // Integrator (§5).
    /// Relative local-error tolerance of the adaptive BDF2.
    pub tolerance: f64,
    /// Largest time step \[s\].
    pub dt_max: f64,
    /// First step of each stage (start, tilt) \[s\].
    pub dt_initial: f64,
    /// Smallest step before the run is declared failed \[s\].
    pub dt_min: f64,
    /// Largest growth ratio of consecutive steps (variable-step BDF2 is
    /// zero-stable below 1 + √2).
    pub max_ratio: f64,
    /// Absolute error scale of φ and φ_pl [-].
    pub phi_scale: f64,
    /// Pressure scale of the error weights of p, p_ss, and of φ_pl and the
    /// normal velocities through the pressures they imply \[Pa\].
    pub pressure_scale: f64,
    /// Absolute error scale of the down-slope velocities [m/s].
    pub velocity_scale: f64,
    /// Absolute error scale of the bed-normal velocities [m/s].
    pub normal_velocity_scale: f64,

    // Newton's method (§5).
    /// Newton iterations per step attempt.
    pub newton_max_iter: usize,
    /// Newton stops when the weighted RMS update is below this fraction of
    /// the local-error tolerance.
    pub newton_fraction: f64,
    /// Trials of the line search per Newton update: the full step and its
    /// halvings (10: down to λ = 1/512).
    pub line_search_halvings: usize,
    /// Widest window of cell rows a line-search trial assembles alone.
    pub window_max_rows: usize,
    /// Step reduction after a failed Newton attempt.
    pub newton_failure_factor: f64,
    /// Consecutive Newton failures in one step that raise the rescue level
    /// (the lagged-viscosity threshold × `rescue_factor`).
    pub rescue_after_failures: usize,
    /// Error-test rejections in one step that raise the rescue level.
    pub rescue_after_rejections: usize,
    /// Factor on the lagged-viscosity threshold per rescue level.
    pub rescue_factor: f64,
    /// Highest rescue level.
    pub rescue_max_level: i32,
    /// Accepted steps after which the rescue level drops by one.
    pub rescue_hold_steps: usize,
    /// Keep the factored Jacobian of the grain-free rows above the bed
    /// through a step attempt's Newton iterations, and where those rows
    /// are linear (SedFoam's drag) model their residual along the update
    /// instead of assembling it (§4). Off: every row is assembled and
    /// factored at every iteration. Single columns only.
    pub reuse_clear_fluid: bool,
    /// Include the pore pressure in the local error test (after a stage's
    /// first two steps, §5). A box's cases turn it off: there p is the
    /// multiplier of the mixture's volume constraint in two directions,
    /// known only to O(1/h) times the velocities' precision (§12).
    pub pressure_error: bool,

    // Linear solver (§12).
    /// How the Newton systems are solved: `"auto"` (the block-banded LU on
    /// a single column, `"columns"` on any other grid), `"direct"` (a
    /// sparse LU per solve on any grid, the column included: the general
    /// path and the tests' reference), `"krylov"` (GMRES preconditioned by
    /// the sparse LU factors of an earlier Jacobian, refactoring when it
    /// does not converge) or `"columns"` (GMRES preconditioned by a
    /// symmetric block Gauss–Seidel sweep over the x-columns, each solved
    /// exactly by the column's banded LU; §12).
    pub linear: Linear,
    /// GMRES stops when the row-scaled residual is below this fraction of
    /// the row-scaled right-hand side.
    pub krylov_tolerance: f64,
    /// GMRES iterations before the current Jacobian is factored instead
    /// (unrestarted GMRES keeps as many vectors of the system's length).
    pub krylov_max_iter: usize,

    // Regularisations of the discretisation (§2, §4, §6).
    /// Half-width of the smoothed upwind switch on the normal velocity [m/s].
    pub upwind_width: f64,
    /// Half-width of the smoothed upwind switch of the fluid's content on
    /// the fluid's normal velocity [m/s].
    pub fluid_upwind_width: f64,
    /// Order of the grains' and the fluid's contents on the faces along the
    /// bed (x, and z on a 3-D grid): 1, the donor cell; 2, the donor
    /// cell's limited linear reconstruction (§2). The bed-normal faces (y)
    /// always take the donor cell.
    pub along_bed_order: usize,
    /// The particle pressure on the cells' edges, between the cells side
    /// by side along the bed (x, z): their linear interpolation, or their
    /// weighted harmonic mean (§2, "Stresses"). Across y it is linear.
    pub along_bed_pressure: AlongBedPressure,
    /// Drag floor added to β_d, keeping the solid momentum regular in
    /// clear fluid [kg m^-3 s^-1].
    pub beta_floor: f64,
    /// Solid fraction below which a cell is dry: its p_ss relaxes to zero.
    pub dry_phi: f64,
    /// Relaxation time of p_ss in dry cells \[s\].
    pub dry_time: f64,
    /// Scale of the dilute tail of the p_ss relaxation (0: off).
    pub dilute_phi: f64,
    /// Particle pressure, in units of P_min, at or below which the
    /// frictional viscosity is lagged at the step's predictor.
    pub ghost_pressure_factor: f64,
    /// |φ| below which a row of cells counts as grain-free (kept rows).
    pub empty_phi: f64,
    /// Largest negative φ accepted in an empty cell (round-off of the
    /// smoothed upwind fluxes), at least ten times the φ error the
    /// tolerance accepts ([`Numerics::phi_floor`]); below it an attempt
    /// fails.
    pub phi_undershoot: f64,
}

impl Default for Numerics {
    fn default() -> Self {
        Numerics {
            tolerance: 1e-4,
            dt_max: 2.0,
            dt_initial: 1e-4,
            dt_min: 1e-9,
            max_ratio: 2.0,
            phi_scale: 1e-3,
            pressure_scale: 1.0,
            velocity_scale: 1e-5,
            normal_velocity_scale: 1e-6,
            newton_max_iter: 20,
            newton_fraction: 0.01,
            line_search_halvings: 10,
            window_max_rows: 24,
            newton_failure_factor: 0.5,
            rescue_after_failures: 3,
            rescue_after_rejections: 8,
            rescue_factor: 100.0,
            rescue_max_level: 3,
            rescue_hold_steps: 50,
            reuse_clear_fluid: true,
            pressure_error: true,
            linear: Linear::Auto,
            krylov_tolerance: 1e-5,
            krylov_max_iter: 100,
            upwind_width: 1e-9,
            fluid_upwind_width: 1e-6,
            along_bed_order: 2,
            along_bed_pressure: AlongBedPressure::Linear,
            beta_floor: 1.0,
            dry_phi: 2e-3,
            dry_time: 1e-4,
            dilute_phi: 5e-3,
            ghost_pressure_factor: 10.0,
            empty_phi: 1e-12,
            phi_undershoot: 1e-6,
        }
    }
}

impl Numerics {
    /// The lowest φ an accepted state may hold: -max(`phi_undershoot`,
    /// 10 `tolerance` `phi_scale`). An undershoot within the local error the
    /// tolerance accepts is error, not a failure (the settling stage runs at
    /// tolerance 1e-3, whose φ error 1e-6 is the default undershoot).
    pub fn phi_floor(&self) -> f64 {
        -self
            .phi_undershoot
            .max(10.0 * self.tolerance * self.phi_scale)
    }
}

/// The linear solver of the Newton systems (`solver.linear`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Linear {
    Auto,
    Direct,
    Krylov,
    Columns,
}

/// How the particle pressure reaches an edge from the cells beside it along
/// the bed (`solver.along_bed_pressure`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AlongBedPressure {
    /// Linear interpolation, as across y.
    Linear,
    /// The weighted harmonic mean: an edge between a column with contacts
    /// and one without carries the weaker side's pressure.
    Harmonic,
}

/// A range check: (dotted key, message) on failure.
pub type Check = Result<(), (String, String)>;

impl Numerics {
    /// Range checks of every setting, as (key, message).
    pub fn validate(&self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        let mut check = |r: Check| {
            if let Err(e) = r {
                out.push(e);
            }
        };
        let key = |k: &str| format!("solver.{k}");
        check(real(&key("tolerance"), self.tolerance, 1e-10, 0.1));
        check(real(&key("dt_max"), self.dt_max, 1e-9, 1e4));
        check(real(&key("dt_min"), self.dt_min, 1e-15, 1.0));
        let bounds_ok =
            real("", self.dt_max, 1e-9, 1e4).is_ok() && real("", self.dt_min, 1e-15, 1.0).is_ok();
        if bounds_ok && self.dt_min > self.dt_max {
            check(Err((
                key("dt_min"),
                format!(
                    "{} is larger than solver.dt_max = {}",
                    self.dt_min, self.dt_max
                ),
            )));
        } else if bounds_ok {
            check(real(
                &key("dt_initial"),
                self.dt_initial,
                self.dt_min,
                self.dt_max,
            ));
        }
        check(real(&key("max_ratio"), self.max_ratio, 1.01, 2.4));
        check(real(&key("phi_scale"), self.phi_scale, 1e-9, 1.0));
        check(real(&key("pressure_scale"), self.pressure_scale, 1e-9, 1e6));
        check(real(
            &key("velocity_scale"),
            self.velocity_scale,
            1e-15,
            1.0,
        ));
        check(real(
            &key("normal_velocity_scale"),
            self.normal_velocity_scale,
            1e-15,
            1.0,
        ));
        check(integer(
            &key("newton_max_iter"),
            self.newton_max_iter,
            2,
            100,
        ));
        check(real(
            &key("newton_fraction"),
            self.newton_fraction,
            1e-6,
            1.0,
        ));
        check(integer(
            &key("line_search_halvings"),
            self.line_search_halvings,
            0,
            30,
        ));
        check(integer(
            &key("window_max_rows"),
            self.window_max_rows,
            0,
            100_000,
        ));
        check(real(
            &key("newton_failure_factor"),
            self.newton_failure_factor,
            0.01,
            0.9,
        ));
        check(integer(
            &key("rescue_after_failures"),
            self.rescue_after_failures,
            1,
            100,
        ));
        check(integer(
            &key("rescue_after_rejections"),
            self.rescue_after_rejections,
            1,
            1000,
        ));
        check(real(&key("rescue_factor"), self.rescue_factor, 1.0, 1e6));
        check(integer(
            &key("rescue_max_level"),
            self.rescue_max_level.max(-1) as usize,
            0,
            10,
        ));
        if self.rescue_max_level < 0 {
            check(Err((
                key("rescue_max_level"),
                format!(
                    "{} is out of range: valid integers 0..=10",
                    self.rescue_max_level
                ),
            )));
        }
        check(integer(
            &key("rescue_hold_steps"),
            self.rescue_hold_steps,
            1,
            1_000_000,
        ));
        check(real(
            &key("krylov_tolerance"),
            self.krylov_tolerance,
            1e-14,
            1e-3,
        ));
        check(integer(
            &key("krylov_max_iter"),
            self.krylov_max_iter,
            1,
            1000,
        ));
        check(real(&key("upwind_width"), self.upwind_width, 1e-15, 1e-3));
        check(real(
            &key("fluid_upwind_width"),
            self.fluid_upwind_width,
            1e-15,
            1e-3,
        ));
        check(integer(&key("along_bed_order"), self.along_bed_order, 1, 2));
        check(real(&key("beta_floor"), self.beta_floor, 1e-6, 1e6));
        check(real(&key("dry_phi"), self.dry_phi, 0.0, 0.1));
        check(real(&key("dry_time"), self.dry_time, 1e-9, 1.0));
        check(real(&key("dilute_phi"), self.dilute_phi, 0.0, 0.05));
        check(real(
            &key("ghost_pressure_factor"),
            self.ghost_pressure_factor,
            0.0,
            1e9,
        ));
        check(real(&key("empty_phi"), self.empty_phi, 0.0, 1e-3));
        check(real(&key("phi_undershoot"), self.phi_undershoot, 0.0, 1e-2));
        out
    }
}

/// `v` in [lo, hi] and finite.
pub fn real(key: &str, v: f64, lo: f64, hi: f64) -> Check {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err((
            key.into(),
            format!(
                "{} is out of range: valid numbers in [{}, {}]",
                number(v),
                number(lo),
                number(hi)
            ),
        ))
    }
}

/// `v` in lo..=hi.
pub fn integer(key: &str, v: usize, lo: usize, hi: usize) -> Check {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err((
            key.into(),
            format!("{v} is out of range: valid integers {lo}..={hi}"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_name_their_key() {
        assert!(Numerics::default().validate().is_empty());
        let n = Numerics {
            tolerance: 0.0,
            dt_min: 3.0,
            newton_max_iter: 1,
            ..Numerics::default()
        };
        let keys: Vec<String> = n.validate().into_iter().map(|(k, _)| k).collect();
        assert_eq!(
            keys,
            [
                "solver.tolerance",
                "solver.dt_min",
                "solver.newton_max_iter"
            ]
        );
    }
}
